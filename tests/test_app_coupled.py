"""The dashboard's whole-arm check (app/coupled.py): verdict, effective loop, matrix uploads, escaping.

Real parts throughout: the bundled 7 x 7 FRF matrix, the robot's coupled-aware defaults
(``design_arm``; the heuristic ones, ~2 s once per process, keep this file fast) and real designs
of the tab's joint. The references are :func:`fjrtune.solver.coupled.check_decentralized` on the
same controllers, and the effective plant computed here from its closed form.
"""

from __future__ import annotations

import dataclasses
import html
import json
import re

import numpy as np
import pytest

from fjrtune.app import coupled
from fjrtune.app.coupled import CoupledRequest, run_coupled, verdict_html
from fjrtune.app.datasets import load_datasets
from fjrtune.app.design_service import design_one
from fjrtune.app.settings import TuneSettings
from fjrtune.robot.controllers import design_arm, robot_spec
from fjrtune.robot.coupled_design import NoMatrixData, arm_matrix
from fjrtune.robot.params import N_JOINTS
from fjrtune.solver.controller import Controller
from fjrtune.solver.coupled import check_decentralized
from fjrtune.solver.frf_matrix import FRFMatrixData

# the payload of tests/test_hostile_web.py (issue 10): a backtick closes inline code, then HTML
HOSTILE_CONFIG = '`<iframe srcdoc="<img src=x onerror=parent.alert(1)>"></iframe>` x'

METHOD = "heuristic"
JOINT = 3


@pytest.fixture(scope="module")
def tab_design():
    """The tab's joint 3, designed as the dashboard does at its default settings."""
    settings = TuneSettings(method=METHOD)
    return design_one(load_datasets()[JOINT], settings, METHOD), settings.spec()


def scaled(design, factor: float):
    """The design with its discrete controller's gain times ``factor``."""
    c = design.discrete
    return dataclasses.replace(design, discrete=Controller(c.num * factor, c.den, c.ts_s))


def reference(design, spec):
    """check_decentralized of the same set: the tab's joint 3, the heuristic defaults elsewhere."""
    controllers = dict(design_arm(METHOD).controllers)
    controllers[JOINT] = design.discrete
    matrix = coupled.bundled_matrix()
    specs = [spec if j == JOINT else robot_spec(j) for j in range(1, N_JOINTS + 1)]
    return matrix, check_decentralized(matrix.configs, [controllers[j] for j in range(1, N_JOINTS + 1)], specs)


def plain(markup: str) -> str:
    """The text a browser shows for the verdict's markup (tags dropped, references decoded)."""
    return html.unescape(re.sub(r"<[^>]+>", "", markup))


def small_matrix(names=None, configs=2) -> FRFMatrixData:
    """The bundled matrix's first configurations as FRFMatrixData (optionally renamed)."""
    cfgs = coupled.bundled_matrix().configs[:configs]
    return FRFMatrixData.from_arrays([c.freq_hz for c in cfgs], [c.response for c in cfgs],
                                     names=names or [c.name for c in cfgs], source="small.csv")


@pytest.mark.parametrize("factor", [1.0, 2.0], ids=["as-designed", "gain-x2"])
def test_the_verdict_is_check_decentralized_of_the_same_set(tab_design, factor):
    design, spec = tab_design
    design = scaled(design, factor)
    matrix, ref = reference(design, spec)
    verdict = run_coupled(CoupledRequest(None, JOINT, METHOD, {JOINT: design}, {JOINT: spec}))
    assert verdict.controllers[JOINT] is design.discrete
    assert verdict.stable == ref.stable
    assert [c.stability.unstable_poles for c in verdict.check.configs] == [c.stability.unstable_poles for c in ref.configs]
    for mine, theirs in zip(verdict.check.configs, ref.configs):
        for a, b in zip(mine.loops, theirs.loops):
            np.testing.assert_allclose(a.L, b.L, rtol=1e-12)
    text = plain(verdict_html(verdict))
    name, mode = ref.least_damped
    assert f"{name} {mode.freq_hz:.2f} Hz, decay {mode.decay_1_s:.2f} 1/s, |z| = {mode.pole_radius(0.001):.5f}" in text
    assert "joint(s) 3 as designed here" in text and "1, 2, 4, 5, 6, 7: heuristic coupled-aware defaults" in text
    if factor == 1.0:
        # the heuristic joint 3 at the dashboard's defaults keeps the arm stable (check_decentralized)
        assert ref.stable and text.startswith("Whole arm: stable on matrix.csv (8 configurations)")
    else:
        # twice its gain does not: check_decentralized finds unstable poles on every configuration
        assert not ref.stable and all(c.stability.unstable_poles > 0 for c in ref.configs)
        assert text.startswith("Whole arm: UNSTABLE on matrix.csv")
        assert all(c.name in text for c in matrix.configs)
        assert mode.decay_1_s < 0  # the least damped mode grows


def test_the_effective_loop_is_the_closed_form_and_not_the_siso_loop(tab_design):
    design, spec = tab_design
    verdict = run_coupled(CoupledRequest(None, JOINT, METHOD, {JOINT: design}, {JOINT: spec}))
    j = JOINT - 1
    for cfg, loop in zip(verdict.matrix.configs, verdict.loops(JOINT)):
        w = 2 * np.pi * cfg.freq_hz
        c = np.stack([verdict.controllers[k].evaluate(w) for k in range(1, N_JOINTS + 1)], axis=1)
        # g_j = G_jj - G_jo C_o (I + G_oo C_o)^-1 G_oj (docs/method.md, "Several joints together")
        o = [k for k in range(7) if k != j]
        G = cfg.response
        goo_co = G[:, o][:, :, o] * c[:, None, o]
        inner = np.linalg.solve(np.eye(6) + goo_co, G[:, o, j][..., None])[..., 0]
        g_eff = G[:, j, j] - np.einsum("ki,ki,ki->k", G[:, j, o], c[:, o], inner)
        np.testing.assert_allclose(loop.L, g_eff * c[:, j], rtol=1e-9)
        # the other loops move what joint 3 sees: L_eff is not G_33 C_3 (the other joints open)
        open_loop = G[:, j, j] * c[:, j]
        assert np.max(np.abs(loop.L / open_loop - 1.0)) > 0.1
    # nor the SISO loop on its own FRF that the Nyquist tab shows
    siso = design.discrete_analysis[0].L
    assert siso.shape == verdict.loops(JOINT)[0].L.shape
    assert np.max(np.abs(verdict.loops(JOINT)[0].L / siso - 1.0)) > 0.1


def test_matrix_uploads_are_detected_checked_and_refused_with_their_line():
    text = small_matrix().to_text()
    assert coupled.is_matrix_csv(text.encode())
    single = load_datasets()[JOINT].to_text().encode()
    assert not coupled.is_matrix_csv(single)
    good = coupled.read_matrix_upload("mine.csv", text.encode())
    assert good.source == "mine.csv" and good.names == ["p1", "p2"]
    np.testing.assert_array_equal(good.configs[0].response, coupled.bundled_matrix().configs[0].response)
    # a broken number: refused with the file and the line
    lines = text.splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("p1,")) + 3
    cells = lines[k].split(",")
    cells[4] = "not-a-number"
    lines[k] = ",".join(cells)
    with pytest.raises(ValueError, match=rf"'broken\.csv', line {k + 1}"):
        coupled.read_matrix_upload("broken.csv", ("\n".join(lines) + "\n").encode())
    with pytest.raises(ValueError, match="empty"):
        coupled.read_matrix_upload("empty.csv", b"")
    with pytest.raises(ValueError, match=r"^FRF matrix file 'big\.csv' is \d+ bytes, over the 1 KiB limit"):
        coupled.read_matrix_upload("big.csv", text.encode(), max_bytes=1024)
    # another robot: a 3 x 3 matrix is no matrix data for the arm
    cfg = coupled.bundled_matrix().configs[0]
    three = FRFMatrixData.from_arrays(cfg.freq_hz, cfg.response[:, :3, :3], names=["a"], source="three.csv")
    with pytest.raises(NoMatrixData, match=r"'three\.csv'.*3 x 3.*no matrix data"):
        coupled.read_matrix_upload("three.csv", three.to_text().encode())


# --- issue "Hardening, round 2", item 6: matrix uploads ------------------------------------------


def test_a_matrix_file_with_more_than_64_kib_of_comments_is_taken_for_a_matrix():
    # the sniffing looked at the first 64 KiB only: past them it found no header and took the file
    # for single-joint data ("unknown column(s) 'output', 'input'")
    text = small_matrix().to_text()
    comments = "".join(f"# measured on the bench, run {k}: notes follow {'.' * 60}\n" for k in range(1500))
    assert len(comments.encode()) > 64 * 1024
    for data in (comments + text, "\r\n".join((comments + text).splitlines()) + "\r\n", "\ufeff\n  \n" + comments + text):
        assert coupled.is_matrix_csv(data.encode())
        assert coupled.read_matrix_upload("commented.csv", data.encode()).names == ["p1", "p2"]
    assert not coupled.is_matrix_csv((comments + load_datasets()[JOINT].to_text()).encode())
    assert not coupled.is_matrix_csv(comments.encode())  # no header at all: the single-joint reader says so


def big_matrix_text(configs: int, lines: int) -> str:
    """A valid 7 x 7 matrix file of ``configs`` configurations x ``lines`` frequencies (short numbers)."""
    pairs = [f"{o},{i}" for o in range(1, N_JOINTS + 1) for i in range(1, N_JOINTS + 1)]
    rows = [f"c{c},{f},{p},{0.001 if p[0] == p[2] else 0.0},0\n" for c in range(configs)
            for f in range(1, lines + 1) for p in pairs]
    return "config,freq_hz,output,input,re,im\n" + "".join(rows)


def test_a_matrix_over_the_design_limits_is_refused_at_upload_and_the_previous_one_stays():
    from types import SimpleNamespace

    from fjrtune.app.dashboard import ClientSession
    from fjrtune.solver.limits import MAX_TOTAL_POINTS

    content = big_matrix_text(5, 2000).encode()  # 10 000 points in all, each configuration within 2000
    # the tab's upload path (read_matrix_upload): refused with the limit, the previous matrix stays the tab's
    previous = arm_matrix(small_matrix())
    shown = []
    tab = SimpleNamespace(matrix=previous, notify_error=lambda title, text: shown.append((title, text)),
                          state=None, notify=None, _after_data_change=None, _upload_notice=None, refused=None,
                          _draw_data=lambda: None)
    tab._refuse_upload = lambda *args: ClientSession._refuse_upload(tab, *args)
    ClientSession._on_matrix_upload(tab, "big.csv", content)
    assert tab.matrix is previous
    (title, text), = shown
    assert tab.refused == (title, text)  # kept for the Data panel until the next upload
    assert title == "Upload refused: big.csv"
    assert re.match(rf"FRF file 'big\.csv': 10000 frequency points in all \(5 configurations\), at most "
                    rf"{MAX_TOTAL_POINTS}; resample to <= 1600 points per configuration", text), text
    assert text.endswith("The previous matrix data stays active.")


BAD_FIELDS = {  # the metadata line, the words of the message (file and line are checked too)
    "negative theta": ("# theta.p1: 0.14 3.7 -0.5 1.0 0.04 0.07 0.007", "value 3 of 7 is -0.5", "must be positive"),
    "zero theta": ("# theta.p1: 0.14 3.7 0.5 1.0 0.0 0.07 0.007", "value 5 of 7 is 0.0", "kg m^2"),
    "short pose": ("# pose.p1: 0.1 -0.3 0.2", "3 value(s), expected 7", "joint angles q1 ... q7 in rad"),
    "long pose": ("# pose.p1: 0 0 0 0 0 0 0 0", "8 value(s), expected 7", "in rad"),
    "huge pose": ("# pose.p1: 0.1 1e308 0 0 0 0 0", "q2 = 1e+308 rad is outside -4π .. 4π", "give the joint angles in rad"),
    "degrees": ("# pose.p1: 0 -20 0 -120 0 90 45", "q2 = -20.0 rad is outside", "two turns"),
}


@pytest.mark.parametrize("case", sorted(BAD_FIELDS))
def test_a_bad_theta_or_pose_is_refused_with_file_line_and_fix(case, tmp_path, capsys):
    # accepted without a word before: the checks are the parser's, so the CLI refuses them too
    from fjrtune.app import cli
    from fjrtune.solver.gains import gains_set_to_dict

    meta, *words = BAD_FIELDS[case]
    body = small_matrix().to_text().splitlines()
    line = next(k for k, text in enumerate(body) if not text.startswith("#")) + 1  # the metadata line, before the header
    text = "\n".join(body[: line - 1] + [meta] + body[line - 1:]) + "\n"
    with pytest.raises(ValueError) as refused:
        coupled.read_matrix_upload("poses.csv", text.encode())
    message = str(refused.value)
    assert message.startswith(f"FRF matrix file 'poses.csv', line {line}: metadata '{meta[2:].split(':')[0]}': "), message
    assert all(w in message for w in words), message
    path = tmp_path / "poses.csv"
    path.write_text(text, encoding="utf-8")
    gains = tmp_path / "set.json"
    gains.write_text(json.dumps(gains_set_to_dict({j: d.gains() for j, d in design_arm(METHOD).designs.items()})))
    assert cli.main(["check", str(gains), "--frf", str(path)]) != 0
    err = capsys.readouterr().err
    assert f"FRF matrix file 'poses.csv', line {line}: " in err and all(w in err for w in words), err


def test_a_valid_theta_and_pose_are_read():
    text = small_matrix().to_text()
    meta = "# theta.p1: 0.1447 3.711 0.5068 1.046 0.04175 0.06777 0.006687\n# pose.p1: -0.5 -0.35 0 -2.6 0.07 1.95 12.5\n"
    cfg = FRFMatrixData.from_text(meta + text).configs[0]
    assert cfg.theta[1] == 3.711 and cfg.pose[-1] == 12.5


def test_joint_labels_in_another_order_are_put_in_joint_order():
    cfg = coupled.bundled_matrix().configs[0]
    rev = list(range(6, -1, -1))
    data = FRFMatrixData.from_arrays(cfg.freq_hz, cfg.response[:, rev][:, :, rev], names=["p1"],
                                     labels=[f"joint{j + 1}" for j in rev], source="reversed.csv")
    np.testing.assert_array_equal(arm_matrix(data).configs[0].response, cfg.response)


def test_a_hostile_configuration_name_is_escaped_in_the_verdict(tab_design):
    design, spec = tab_design
    names = [HOSTILE_CONFIG, HOSTILE_CONFIG + " 2"]
    matrix = arm_matrix(small_matrix(names))
    # the doubled gain makes a least damped mode (growing) on these configurations
    verdict = run_coupled(CoupledRequest(matrix, JOINT, METHOD, {JOINT: scaled(design, 2.0)}, {JOINT: spec},
                                         {JOINT: '<img src=x onerror=alert(3)>.csv'}))
    assert verdict.check.least_damped is not None and verdict.check.least_damped[0] in names
    for text in (verdict_html(verdict), coupled.configs_table_html(verdict)):
        assert "<iframe" not in text and "<img" not in text and "`" not in text and "onerror=" not in text
        assert HOSTILE_CONFIG in plain(text)
    assert "<img src=x onerror=alert(3)>.csv" in plain(verdict_html(verdict))
    assert "<iframe" not in coupled.no_matrix_html(f"'{HOSTILE_CONFIG}'")


def test_the_preview_runs_the_checked_set(tab_design):
    # the drumming preview's controllers: the tab's joint at its settings, the method's
    # coupled-aware defaults elsewhere, the same set run_coupled checks; the notes give its verdict
    from fjrtune.app.preview import PreviewJob, preview_controllers
    from fjrtune.app.design_service import DesignRequest

    design, spec = tab_design
    frf = load_datasets()[JOINT]
    job = PreviewJob({JOINT: DesignRequest(JOINT, frf, TuneSettings(method=METHOD))}, "model", METHOD)
    controllers, notes = preview_controllers(job, METHOD)
    verdict = run_coupled(CoupledRequest(None, JOINT, METHOD, {JOINT: design}, {JOINT: spec}))
    assert sorted(controllers) == list(range(1, N_JOINTS + 1))
    for j in range(1, N_JOINTS + 1):
        np.testing.assert_array_equal(controllers[j].num, verdict.controllers[j].num)
        np.testing.assert_array_equal(controllers[j].den, verdict.controllers[j].den)
    assert any("joints 1, 2, 4, 5, 6, 7 at the coupled-aware defaults, joint(s) 3 as designed in this tab" in n for n in notes)
    assert notes[-1].startswith(f"heuristic: whole arm on matrix.csv {'stable' if verdict.stable else 'UNSTABLE'}")


def test_data_for_joints_the_matrix_lacks_is_no_matrix_data(tab_design):
    design, spec = tab_design
    with pytest.raises(NoMatrixData, match=r"joint\(s\) 8"):
        run_coupled(CoupledRequest(None, 8, METHOD, {8: design}, {8: spec}))
    assert plain(coupled.no_matrix_html("joint(s) 8")).startswith("Whole arm: no matrix data (joint(s) 8)")


# --- issue 20, item 1: the user's own joint data is not given the Panda's verdict ----------------


def test_own_joint_data_is_not_checked_on_the_bundled_matrix_and_says_why(tab_design):
    from fjrtune.app.state import SessionState

    design, spec = tab_design
    data = load_datasets()
    mine = data[JOINT].with_source("mine.csv")  # the same numbers from a file: the user's data
    state = SessionState(data, JOINT, closed_joints={1, 2, 4}, matrix_names=coupled.bundled_matrix().names)
    assert coupled.own_data(state.datasets, state.settings) == {}  # the bundled arm: checked as before
    state.replace_data(JOINT, mine)
    assert coupled.own_data(state.datasets, state.settings) == {JOINT: "mine.csv"}
    state.update_settings(dataclasses.replace(state.settings[JOINT], closed=True))
    assert coupled.own_data(state.datasets, state.settings) == {}  # on the matrix's effective plant: the matrix's joint
    # on the bundled (Panda's) matrix: no verdict, the reason and the fix
    sources = {JOINT: "mine.csv"}
    with pytest.raises(coupled.NotChecked) as refused:
        run_coupled(CoupledRequest(None, JOINT, METHOD, {JOINT: design}, {JOINT: spec}, sources))
    assert isinstance(refused.value, NoMatrixData)  # the tab shows it where "no matrix data" goes
    assert plain(coupled.unchecked_html(refused.value)) == (
        "Whole arm: not checked: your data for joint 3 (mine.csv) is not the bundled Panda's; "
        "upload the matrix FRF of your arm to check all joints together")
    # several joints, and a hostile file name, escaped
    two = {3: "a.csv", 5: "<img src=x onerror=alert(1)>.csv"}
    text = coupled.unchecked_html(coupled.NotChecked(coupled.not_checked_reason(two)))
    assert "<img" not in text
    assert "your data for joints 3 (a.csv), 5 (<img src=x onerror=alert(1)>.csv) is not" in plain(text)
    # on the user's own matrix data: checked, and the line says which data with which matrix
    verdict = run_coupled(CoupledRequest(arm_matrix(small_matrix()), JOINT, METHOD, {JOINT: design}, {JOINT: spec}, sources))
    assert verdict.matrix.source == "small.csv"
    assert "joint 3 designed on your mine.csv, checked with small.csv" in plain(verdict_html(verdict))
    assert plain(coupled.unchecked_html(NoMatrixData("joint(s) 8"))).startswith("Whole arm: no matrix data (joint(s) 8)")


# --- issue 21, item 4: a scheduled tab's whole-arm check, frozen at each configuration --------------


SCHEDULED = 1  # the bundled joint 1: the quickest to schedule (3-4 s), its theta M11 spans 35x


@pytest.fixture(scope="module")
def scheduled_tab():
    """A tab as the dashboard holds it: joint 1 with an affine schedule (fjrtune, on its own FRF),
    joint 3 with the heuristic design and the current joint (so that the heuristic's defaults, ~2 s,
    close the others rather than fjrtune's, 10-40 s)."""
    from fjrtune.app.design_service import DesignCache, run_design
    from fjrtune.app.state import SessionState

    data = load_datasets()
    state = SessionState({SCHEDULED: data[SCHEDULED], JOINT: data[JOINT]}, joint=SCHEDULED)
    cache = DesignCache()
    scheduled = dataclasses.replace(state.settings[SCHEDULED], closed=False, schedule="affine")
    assert state.accept(run_design(state.update_settings(scheduled), cache=cache))
    state.select_joint(JOINT)
    assert state.accept(run_design(state.update_settings(TuneSettings(method=METHOD)), cache=cache))
    assert state.outcomes[SCHEDULED].schedule is not None, state.outcomes[SCHEDULED].scheduled.result.diagnosis
    return state


def frozen_reference(matrix, controllers, schedule, joint, specs):
    """The check of ``controllers`` with ``joint``'s ``schedule`` frozen by hand at each
    configuration's theta of that joint, clamped to its verified range (what the drive runs there),
    one configuration at a time with check_decentralized; and the thetas it froze at."""
    lo, hi = schedule.theta_range
    configs, thetas = [], []
    for cfg in matrix.configs:
        theta = min(max(float(cfg.theta[joint - 1]), lo), hi)
        thetas.append(theta)
        frozen = {**controllers, joint: schedule.at(theta)}
        configs += check_decentralized((cfg,), [frozen[j] for j in range(1, N_JOINTS + 1)], specs).configs
    return configs, thetas


def test_a_scheduled_tab_is_checked_with_its_schedule_frozen_at_each_configuration_s_theta(scheduled_tab, monkeypatch):
    from fjrtune.app import gui_arm
    from fjrtune.app.gui_arm import current_set, render_coupled
    from fjrtune.solver.multiloop import check_controllers

    state = scheduled_tab
    outcome = state.outcomes[SCHEDULED]
    request = current_set(state, None)
    # the tab's set: the schedule as the drive runs it (in z at 1 kHz), beside the fixed design
    assert request.schedules == {SCHEDULED: outcome.scheduled} and request.designs[SCHEDULED] is outcome.design
    assert request.method == METHOD
    verdict = run_coupled(request)
    drive = outcome.scheduled.discrete
    assert drive.ts_s == 0.001 and verdict.controllers[SCHEDULED] is drive
    # the reference: each configuration checked with the schedule frozen by hand at the matrix's theta of joint 1
    matrix = coupled.bundled_matrix()
    fixed = {**design_arm(METHOD).controllers, JOINT: state.outcomes[JOINT].design.discrete}
    specs = [request.specs.get(j) or robot_spec(j) for j in range(1, N_JOINTS + 1)]
    ref, thetas = frozen_reference(matrix, fixed, drive, SCHEDULED, specs)
    assert [c.name for c in verdict.check.configs] == matrix.names
    for mine, theirs in zip(verdict.check.configs, ref):
        assert (mine.stability.stable, mine.stability.unstable_poles) == (theirs.stability.stable, theirs.stability.unstable_poles)
        for a, b in zip(mine.loops, theirs.loops):
            np.testing.assert_array_equal(a.L, b.L)
    use = verdict.schedules[SCHEDULED]
    assert use.frozen and use.thetas == pytest.approx(thetas, rel=0, abs=0)
    # the bundled matrix's M11 (0.145-2.80 kg m^2) lies inside the range verified on joint 1's FRF (0.109-3.77)
    assert use.clamped == () and use.theta_range == drive.theta_range
    # frozen, not the fixed design: joint 1's loop differs from the fixed set's check, which is
    # check_controllers' fixed path exactly as before (bit for bit)
    as_fixed = run_coupled(dataclasses.replace(request, schedules={}))
    before = check_controllers(matrix, {**fixed, SCHEDULED: outcome.design.discrete}, specs)
    assert as_fixed.schedules == {} and as_fixed.controllers[SCHEDULED] is outcome.design.discrete
    for mine, theirs in zip(as_fixed.check.configs, before.configs):
        for a, b in zip(mine.loops, theirs.loops):
            np.testing.assert_array_equal(a.L, b.L)
    assert max(np.max(np.abs(a.loops[0].L / b.loops[0].L - 1)) for a, b in zip(verdict.check.configs, before.configs)) > 0.01
    # the line says so, in the part the status shows unfolded
    text = plain(verdict_html(verdict))
    head = text.split(" · ")[0]
    assert head.startswith(f"Whole arm: {'stable' if verdict.stable else 'UNSTABLE'} on matrix.csv (8 configurations; "
                           "joint 1: schedule frozen at each configuration's theta)"), head
    assert "schedule" not in plain(verdict_html(as_fixed))  # a fixed tab's line as before
    # the Coupled tab's SISO curves are the drive's schedule frozen at joint 1's own configurations
    drawn = {}

    def draw(effective, siso, spec, title="", label=""):
        drawn.update(effective=effective, siso=siso, title=title)
        return None

    monkeypatch.setattr(gui_arm.plots, "draw_coupled_nyquist", draw)
    render_coupled(dataclasses.replace(verdict, request=dataclasses.replace(request, joint=SCHEDULED)))
    assert drawn["siso"] == list(outcome.scheduled.discrete_analysis)
    assert drawn["effective"] == verdict.loops(SCHEDULED)
    assert "its schedule frozen at each configuration" in plain(drawn["title"])


def test_a_schedule_on_matrix_data_without_theta_is_checked_fixed_and_the_line_says_what_to_do(scheduled_tab):
    from fjrtune.app.gui_arm import current_set
    from fjrtune.app.gui_render import whole_arm_markdown

    state = scheduled_tab
    outcome = state.outcomes[SCHEDULED]
    matrix = arm_matrix(small_matrix())  # from arrays: no theta on its configurations
    assert all(cfg.theta is None for cfg in matrix.configs)
    request = current_set(state, matrix)
    verdict = run_coupled(request)  # no traceback: a verdict of the fixed design
    assert verdict.controllers[SCHEDULED] is outcome.design.discrete
    use = verdict.schedules[SCHEDULED]
    assert not use.frozen and use.thetas == ()
    reference = run_coupled(dataclasses.replace(request, schedules={}))  # the same set as fixed designs
    for mine, theirs in zip(verdict.check.configs, reference.check.configs):
        for a, b in zip(mine.loops, theirs.loops):
            np.testing.assert_array_equal(a.L, b.L)
    text = plain(verdict_html(verdict))
    head, *details = text.split(" · ")
    assert ("(2 configurations; the matrix data carry no theta for joint 1: the whole-arm check uses the fixed design)"
            in head), head
    assert details[-1] == ("to check joint 1's schedule, give each configuration of the matrix data its theta (none on p1, "
                           "p2): a '# theta.<config>:' line of the 7 joints' values (docs/formats.md)")
    assert "&#60;config&#62;" in verdict_html(verdict)  # escaped, not a tag
    assert "<details>" in whole_arm_markdown(verdict_html(verdict))
    # the tab keeps its schedule: nothing is changed by the check
    assert state.outcomes[SCHEDULED] is outcome and state.settings[SCHEDULED].schedule == "affine"


def test_a_schedule_is_clamped_to_its_verified_range_where_the_matrix_theta_lies_outside(tab_design):
    # a hand-made schedule of joint 3: its heuristic design's gain times (1 + 0.3 x), verified over
    # only the middle of the matrix's theta of joint 3 (0.38-1.38 kg m^2)
    from types import SimpleNamespace

    from fjrtune.solver.scheduled import ScheduledController

    design, spec = tab_design
    c = design.discrete
    lo, hi = 0.6, 1.0
    schedule = ScheduledController((c.num, 0.3 * c.num), (c.den, np.zeros_like(c.den)), 0.8, 0.2, (lo, hi), c.ts_s)
    request = CoupledRequest(None, JOINT, METHOD, {JOINT: design}, {JOINT: spec},
                             schedules={JOINT: SimpleNamespace(discrete=schedule)})
    verdict = run_coupled(request)
    matrix = coupled.bundled_matrix()
    theta = np.array([cfg.theta[JOINT - 1] for cfg in matrix.configs])
    use = verdict.schedules[JOINT]
    np.testing.assert_array_equal(use.thetas, np.clip(theta, lo, hi))
    assert use.clamped == tuple(n for n, t in zip(matrix.names, theta) if not lo <= t <= hi) and use.clamped
    specs = [spec if j == JOINT else robot_spec(j) for j in range(1, N_JOINTS + 1)]
    ref, _ = frozen_reference(matrix, dict(design_arm(METHOD).controllers), schedule, JOINT, specs)
    for mine, theirs in zip(verdict.check.configs, ref):
        for a, b in zip(mine.loops, theirs.loops):
            np.testing.assert_array_equal(a.L, b.L)
    assert f"clamped to its verified range 0.6-1 at {', '.join(use.clamped)}" in plain(verdict_html(verdict))
