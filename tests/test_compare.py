"""fjrtune compare: every method's coupled-aware default designs on the drumming task.

Outcomes: the RMS tracking errors and the acoustic consistency land in the table and the JSON,
and the tracking order of the methods is pinned where it holds by a clear margin (fjrtune at
least 5 % ahead of the heuristic on joints 1-3 with and without impact and on joint 4 without,
ahead of the model-based design on joints 1 and 3 without impact, ahead of the heuristic on joint 6
without impact). The paper's claim (Fig. 11: fjrtune lowest on joints 1-6, free and impact) does
not hold on joint 2 and, with impact, on joints 4 and 5 (docs/results.md, "The drumming task"); it is
a strict xfail, so that it is noticed when it starts to hold. Designs come from the process cache of robot.controllers (made once).

The "fjrtune scheduled" column (issue 21; compare's default, degree 1; ``--schedule 0`` leaves it
out): fjrtune's coupled design with joints scheduled on M(q)[j, j]; it is stable together frozen at
every pose, and ahead of the fixed fjrtune design by at least 5 % on joints 1-3 without impact and on
joints 1 and 3 with impact (the joints of the largest inertia spreads; docs/arm.md, "Gain-scheduled
joints"). Below the tables one line per joint says whether it is scheduled and, if not, why.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from fjrtune.app import robot_commands


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory):
    """compare with its defaults (the scheduled column included): the JSON and stdout."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("compare") / "fast.json"
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert robot_commands.run(["compare", "--transition", "0.4", "--json", str(out)]) == 0
    return json.loads(out.read_text()), text.getvalue()


@pytest.fixture(scope="module")
def fast(fast_run):
    return fast_run[0]


def rms(doc, method: str, joint: int, key: str) -> float:
    m = next(m for m in doc["methods"] if m["method"] == method)
    return m["joints"][joint - 1][key]


def test_compare_reports_rms_and_acoustic_consistency(fast):
    assert fast["format"] == "fjrtune.drumming-compare/1" and fast["transition_s"] == 0.4
    assert [m["method"] for m in fast["methods"]] == ["fjrtune", "model", "heuristic", "fjrtune scheduled"]
    for m in fast["methods"]:
        if m["method"] == "fjrtune scheduled":
            assert m["design"]["coupled_stable"] and m["design"]["fixed_design"]["converged"]
            assert m["design"]["max_task_pole_radius"] <= 0.998  # every mode along the task decays at 2 1/s or faster
        else:
            assert m["design"]["coupled_stable"] and m["design"]["converged"]
        assert all(s["time_s"] is not None for s in m["strikes"])           # 8 of 8 strikes land
        assert [a["drum"] for a in m["acoustic"]] == ["D1", "D2", "D3", "D4"]
        for a in m["acoustic"]:
            f1, f2 = a["peak_force_n"]
            assert a["force_mismatch_n"] == pytest.approx(abs(f1 - f2))
            e1, e2 = a["timing_error_s"]
            assert a["timing_mismatch_s"] == pytest.approx(abs(e1 - e2))
            assert a["timing_mismatch_s"] < 0.02 and a["force_mismatch_rel"] < 0.2   # the two strikes sound alike


@pytest.mark.parametrize("joint, key", [(j, k) for j in (1, 2, 3) for k in ("rms_no_impact_rad", "rms_impact_rad")]
                         + [(4, "rms_no_impact_rad")])
def test_fjrtune_tracks_better_than_the_heuristic_on_joints_1_to_4(fast, joint, key):
    assert rms(fast, "fjrtune", joint, key) < 0.95 * rms(fast, "heuristic", joint, key)


def test_the_stiffness_bound_wins_joint_6_without_impact(fast):
    # the strikes' recovery outside the windows: with the default spec's K = 46 Nm/rad fjrtune's
    # joint 6 tracks at 26.0 mrad against the heuristic's 28.9 (docs/results.md; 39.7 without K)
    assert rms(fast, "fjrtune", 6, "rms_no_impact_rad") < 0.95 * rms(fast, "heuristic", 6, "rms_no_impact_rad")


@pytest.mark.parametrize("joint", [1, 3])
def test_fjrtune_tracks_better_than_the_model_based_design(fast, joint):
    assert rms(fast, "fjrtune", joint, "rms_no_impact_rad") < rms(fast, "model", joint, "rms_no_impact_rad")


@pytest.mark.xfail(strict=True, reason="joint 2 and, with impact, joints 4 and 5: the stiffness the strikes "
                                       "ask is beyond what the margins allow on joints 2 and 4 (docs/results.md)")
def test_paper_claim_fjrtune_lowest_on_joints_1_to_6(fast):
    for joint in range(1, 7):
        for key in ("rms_no_impact_rad", "rms_impact_rad"):
            assert rms(fast, "fjrtune", joint, key) < min(rms(fast, m, joint, key) for m in ("model", "heuristic"))


@pytest.mark.parametrize("joint, key", [(j, "rms_no_impact_rad") for j in (1, 2, 3)] + [(j, "rms_impact_rad") for j in (1, 3)])
def test_the_schedule_tracks_better_than_the_fixed_design(fast, joint, key):
    assert rms(fast, "fjrtune scheduled", joint, key) < 0.95 * rms(fast, "fjrtune", joint, key)


def test_each_joint_says_whether_it_is_scheduled(fast_run):
    """One line per joint below the tables, the same lines as the JSON's design status: scheduled
    over the verified theta range with its zeta over the fixed design's on the poses, or the fixed
    design and why (joint 7: M77 is the hand's inertia about its own axis, one value at every
    pose). Joints 1-6 are scheduled; joint 6's M66 does not move along the task, and its line says
    that the schedule runs there as one frozen controller."""
    doc, out = fast_run
    design = next(m for m in doc["methods"] if m["method"] == "fjrtune scheduled")["design"]
    status = design["status"]
    assert sorted(status, key=int) == [str(j) for j in range(1, 8)]
    block = out[out.index("fjrtune scheduled (degree 1 on theta = M(q)[j,j]; stable together"):].splitlines()
    assert block[1:8] == [f"  joint {j}: {status[str(j)]}" for j in range(1, 8)]
    for j in range(1, 8):
        if j in design["scheduled_joints"]:
            lo, hi = design["theta_range"][str(j)]
            assert status[str(j)].startswith(f"scheduled, verified for theta {lo:.4g}-{hi:.4g} kg m^2, zeta +")
            gain = 100 * (np.array(design["zetas_rad_s"][str(j)]) / np.array(design["fixed_zetas_rad_s"][str(j)]) - 1)
            top = gain.max()
            assert f"-{top:.0f} % over the fixed design" in status[str(j)] or f"-{top:.1f} % over" in status[str(j)]
        else:
            assert status[str(j)].startswith("fixed design: ") and len(status[str(j)]) < 160
    assert set(design["scheduled_joints"]) == {1, 2, 3, 4, 5, 6}
    assert status["6"].endswith("; on this task M66 stays at 0.06758 kg m^2: the schedule runs there as one frozen controller")
    assert not any("frozen controller" in status[str(j)] for j in (1, 2, 3, 4, 5))
    assert design["max_task_pole_radius"] <= 0.998
    assert status["7"].startswith("fixed design: theta is 0.006687 kg m^2 at every pose")


def test_the_table_has_the_scheduled_column():
    from fjrtune.app.robot_commands import compare_table
    from fjrtune.robot.drumming import JointReport

    rows = [(m, [JointReport(1, 1e-3, 2e-3, 3e-3)]) for m in ("fjrtune", "fjrtune scheduled")]
    head, line = compare_table(rows).splitlines()[1:]
    assert head == f"joint  {'fjrtune free':>14}  {'fjrtune impact':>14}  {'fjrtune scheduled free':>24}  {'fjrtune scheduled impact':>24}"
    # the fixed columns as before (14 wide); each value under its own heading's end
    assert line == f"{1:5d}  {1.0:14.3f}  {2.0:14.3f}  {1.0:24.3f}  {2.0:24.3f}"
    assert len(head) == len(line)


def test_compare_slow_transition_table_without_the_schedule(tmp_path, capsys):
    out = tmp_path / "slow.json"
    assert robot_commands.run(["compare", "--transition", "1.0", "--schedule", "0", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "acoustic consistency" in text and "RMS tracking error" in text
    assert "scheduled" not in text  # --schedule 0: the methods' columns only, no schedule lines
    doc = json.loads(out.read_text())
    assert doc["transition_s"] == 1.0 and all(len(m["acoustic"]) == 4 for m in doc["methods"])
    assert [m["method"] for m in doc["methods"]] == ["fjrtune", "model", "heuristic"]
