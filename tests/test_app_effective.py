"""The dashboard's designs on the effective plant ("other joints closed", app/effective.py).

Outcome: an untouched tab designs each joint on its effective FRF (the bundled matrix data with
the other joints at the method's coupled-aware defaults), and that design closed with the others
is stable on the matrix data. Before this, joint 3's SISO design (on its own FRF) with the
others' defaults was unstable there (issue 9, point 3).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fjrtune.app import coupled, effective
from fjrtune.app.datasets import is_bundled, load_datasets
from fjrtune.app.design_service import DesignRequest, run_design
from fjrtune.app.settings import TuneSettings
from fjrtune.app.state import SessionState
from fjrtune.robot.controllers import robot_spec
from fjrtune.robot.coupled_design import DESIGN_BAND_MIN_HZ, MIN_DECAY_1_S, task_pole_radii
from fjrtune.robot.params import N_JOINTS
from fjrtune.solver.multiloop import check_controllers

ARM = tuple(range(1, N_JOINTS + 1))


def untouched_tab_design(joint: int, method: str):
    """What a new tab designs for ``joint`` with ``method``: the default settings with the other
    joints closed (the box is on for the bundled data), nobody else designed in the tab, so the
    other joints at ``method``'s defaults; the design worker's path (effective_request_frf)."""
    state = SessionState(load_datasets(), joint, closed_joints=ARM, matrix_names=coupled.bundled_matrix().names)
    settings = state.settings[joint]
    assert settings.closed and is_bundled(state.datasets[joint])
    loops = effective.ClosedLoops(None, method, {})
    frf = effective.effective_request_frf(joint, loops)
    settings = replace(state.settings[joint], method=method)  # the tab's defaults: the robot's spec
    request = DesignRequest(joint, state.datasets[joint], settings, closed=loops)
    outcome = run_design(request, frf=frf, incumbent=effective.default_design(joint, settings))
    controllers = {**coupled.wait_defaults(method), joint: outcome.design.discrete}
    return frf, outcome, controllers


def whole_arm(controllers):
    matrix = coupled.bundled_matrix()
    return check_controllers(matrix, controllers, [robot_spec(j) for j in ARM])


@pytest.mark.parametrize("joint", ARM)
def test_an_untouched_tab_s_fjrtune_design_is_stable_with_the_others_closed(joint):
    frf, d, controllers = untouched_tab_design(joint, "fjrtune")
    assert frf.names == coupled.bundled_matrix().names  # the matrix data's configurations
    check = whole_arm(controllers)
    assert check.stable, f"joint {joint}: the tab's design with the others' defaults is unstable on the matrix data"


def test_an_untouched_tab_s_heuristic_design_of_joint_3_is_stable_with_the_others_closed():
    _, _, controllers = untouched_tab_design(3, "heuristic")
    assert whole_arm(controllers).stable


@pytest.mark.parametrize("method", ["fjrtune", "model", "heuristic"])
@pytest.mark.parametrize("joint", ARM)
def test_an_untouched_tab_s_design_keeps_every_mode_of_the_drumming_task_decaying(joint, method):
    # issue 9, point 3: on the linearized arm along the task (drive delay included) every mode
    # decays at >= 2 1/s: |z| <= exp(-2 1/s * 1 ms) ~ 0.998. Measured (session 5, robot spec):
    # fjrtune 0.99669-0.99674, model 0.99739 and heuristic 0.99748 on every joint (the default
    # kept on all joints for the model, on 1-4 and 7 for the heuristic, on 2, 3 and 5-7 for
    # fjrtune). Before the
    # coupled-aware default was offered next to the redesign, the heuristic's redesigns on the
    # effective plant of joints 1-4 (crossover placed below the other loops' modes) reached
    # 0.99936-0.99962.
    _, _, controllers = untouched_tab_design(joint, method)
    _, radius = task_pole_radii(controllers)
    assert radius.max() <= np.exp(-MIN_DECAY_1_S * 0.001) + 1e-6


def test_the_heuristic_s_redesign_gives_way_to_its_default_where_that_reaches_more():
    # joint 3's heuristic redesign on the effective plant reaches zeta ~2.2 rad/s (measured), the
    # heuristic's coupled-aware default carried over to the same plant ~9.9 rad/s: the default is
    # shown, and the status line says why
    frf, outcome, _ = untouched_tab_design(3, "heuristic")
    assert outcome.choice.startswith("the coupled-aware default carried over")
    default = effective.default_design(3, outcome.request.settings)
    assert outcome.design.frf is frf and not outcome.design.discrete_violations
    np.testing.assert_allclose(outcome.design.discrete.den, default.discrete.den, rtol=0, atol=0)
    assert outcome.design.zeta_rad_s > 2 * outcome.redesign_zeta_rad_s  # the redesign's zeta, in the status's Details


def test_effective_frfs_are_cached_and_carry_the_matrix_poses():
    matrix = coupled.bundled_matrix()
    others = {k: c for k, c in coupled.wait_defaults("fjrtune").items() if k != 2}
    a = effective.effective_data(matrix, 2, others)
    assert effective.effective_data(matrix, 2, dict(others)) is a  # a slider move recomputes nothing
    assert min(c.freq_hz[0] for c in a.configs) >= DESIGN_BAND_MIN_HZ
    for cfg in matrix.configs:
        q = effective.matrix_pose(matrix, cfg.name)
        assert q is not None and q.shape == (7,)
        np.testing.assert_allclose([float(v) for v in a.metadata[f"pose.{cfg.name}"].split()], q, rtol=0, atol=0)
    # another controller of one other joint is another plant
    changed = {**others, 5: type(others[5])(others[5].num * 0.9, others[5].den, others[5].ts_s)}
    b = effective.effective_data(matrix, 2, changed)
    assert b is not a and not np.allclose(b.configs[0].response, a.configs[0].response)


def test_the_closed_box_switches_the_configurations_and_uploads_start_as_measured():
    data = load_datasets()
    names = coupled.bundled_matrix().names
    state = SessionState(data, 3, closed_joints=ARM, matrix_names=names)
    assert state.names == names and state.config == names[0]
    state.update_settings(TuneSettings(closed=False))
    assert state.names == data[3].names and state.config == data[3].names[0]
    state.update_settings(TuneSettings(closed=True))
    state.replace_data(3, data[3].with_source("upload.csv"))
    assert not state.settings[3].closed  # uploaded single-joint data: designed as measured
    nomatrix = SessionState(data, 3, closed_joints=ARM, matrix_names=None)
    assert not nomatrix.settings[3].closed
    with pytest.raises(ValueError, match="no matrix data"):
        nomatrix.update_settings(TuneSettings(closed=True))
    assert not nomatrix.settings[3].closed  # the previous settings stay


def test_a_user_s_own_joint_design_is_not_closed_into_the_bundled_arm():
    # Issue 20 item 1: a controller tuned on a user's own joint data (not the bundled arm's) was
    # closed into the Panda's matrix as that joint's loop when another joint was designed with the
    # others closed. With the bundled matrix such a joint is closed by the method's default instead
    # (with_closed's ``foreign``); the Panda's own joints keep the tab's designs.
    from types import SimpleNamespace

    from fjrtune.app.design_service import with_closed
    from fjrtune.solver.plants import benchmark_family

    data = load_datasets()
    _, theirs = benchmark_family(n_freq=60)
    datasets = {1: data[1], 2: theirs}
    outcomes = {j: SimpleNamespace(design=SimpleNamespace(discrete=f"C{j}"), request=SimpleNamespace(frf=frf))
                for j, frf in datasets.items()}
    settings = {1: TuneSettings(closed=True), 2: TuneSettings(closed=False), 3: TuneSettings(closed=True)}
    foreign = coupled.own_data(datasets, settings)
    assert set(foreign) == {2}
    request = DesignRequest(3, data[3], settings[3])
    closed = with_closed(request, None, outcomes, datasets, foreign).closed
    assert dict(closed.designs) == {1: "C1"}
    # without the foreign set (a user's matrix: their joint data is of that arm) both are closed
    assert dict(with_closed(request, None, outcomes, datasets).closed.designs) == {1: "C1", 2: "C2"}
    # a request designed as measured closes nothing
    assert with_closed(replace(request, settings=TuneSettings(closed=False)), None, outcomes, datasets, foreign).closed is None


# --- issue 21: a scheduled joint closed with its drive's schedule, frozen at each configuration ----


SCHEDULED = 1  # the other joint that runs a schedule
DESIGNED = 3   # the joint designed with the others closed


def hand_schedule(c, lo: float, hi: float):
    """A schedule of joint 1 made from its discrete controller ``c``: the gain times (1 + 0.3 x),
    x = (theta - 1.5) / 1.0, verified over [lo, hi] only."""
    from fjrtune.solver.scheduled import ScheduledController

    return ScheduledController((c.num, 0.3 * c.num), (c.den, np.zeros_like(c.den)), 1.5, 1.0, (lo, hi), c.ts_s)


def effective_by_hand(matrix, joint, others, scheduled, schedule):
    """``joint``'s effective FRF with ``scheduled``'s ``schedule`` frozen by hand at each
    configuration's theta of that joint, clamped to its verified range, one configuration at a
    time (loop_responses' fixed path), then effective_frf as the dashboard calls it."""
    from fjrtune.solver.methods import DRIVE_TS_S
    from fjrtune.solver.multiloop import effective_frf, loop_responses

    lo, hi = schedule.theta_range
    c = []
    for p, cfg in enumerate(matrix.configs):
        frozen = {**others, scheduled: schedule.at(min(max(float(cfg.theta[scheduled - 1]), lo), hi))}
        c.append(loop_responses(matrix, {k: v for k, v in frozen.items() if k != joint})[p])
    return effective_frf(matrix, joint, c, DESIGN_BAND_MIN_HZ, DRIVE_TS_S, with_poses=True)


def test_a_scheduled_other_joint_is_closed_frozen_at_each_configuration_s_theta():
    # the known answer: joint 3's effective FRF with joint 1 on a schedule is effective_frf with
    # joint 1's schedule frozen by hand per configuration, to the last bit
    matrix = coupled.bundled_matrix()
    others = {k: c for k, c in coupled.wait_defaults("heuristic").items() if k != DESIGNED}
    theta = np.array([cfg.theta[SCHEDULED - 1] for cfg in matrix.configs])  # M11, 0.145-2.80 kg m^2
    schedule = hand_schedule(others[SCHEDULED], 0.3, 2.0)
    assert np.any(theta < 0.3) and np.any(theta > 2.0)  # some configurations are clamped
    got = effective.effective_data(matrix, DESIGNED, {**others, SCHEDULED: schedule})
    ref = effective_by_hand(matrix, DESIGNED, others, SCHEDULED, schedule)
    assert got.names == ref.names and got.metadata == ref.metadata and got.source == ref.source
    for a, b in zip(got.configs, ref.configs):
        np.testing.assert_array_equal(a.freq_hz, b.freq_hz)
        np.testing.assert_array_equal(a.response, b.response)
        assert a.theta == b.theta
    fixed = effective.effective_data(matrix, DESIGNED, others)
    assert max(np.max(np.abs(a.response / b.response - 1)) for a, b in zip(got.configs, fixed.configs)) > 1e-3
    # cached on the schedule: the same schedule finds the same object, another one (terms or
    # verified range) is another plant
    assert effective.effective_data(matrix, DESIGNED, {**others, SCHEDULED: hand_schedule(others[SCHEDULED], 0.3, 2.0)}) is got
    wider = effective.effective_data(matrix, DESIGNED, {**others, SCHEDULED: hand_schedule(others[SCHEDULED], 0.1, 3.0)})
    assert wider is not got and not np.array_equal(wider.configs[0].response, got.configs[0].response)


def scheduled_outcomes(data, schedule):
    """The tab's outcomes as with_closed reads them: joint 1 running ``schedule`` beside its fixed
    design, joint 2 fixed (stand-ins with the attributes it uses)."""
    from types import SimpleNamespace

    fixed = coupled.wait_defaults("heuristic")
    return {SCHEDULED: SimpleNamespace(design=SimpleNamespace(discrete=fixed[SCHEDULED]), request=SimpleNamespace(frf=data[SCHEDULED]),
                                       schedule=object(), scheduled=SimpleNamespace(discrete=schedule)),
            2: SimpleNamespace(design=SimpleNamespace(discrete=fixed[2]), request=SimpleNamespace(frf=data[2]), schedule=None)}


def test_designing_with_the_others_closed_closes_a_scheduled_joint_with_its_schedule():
    from fjrtune.app.design_service import with_closed
    from fjrtune.app.gui_render import status_markdown

    data = load_datasets()
    defaults = coupled.wait_defaults("heuristic")
    schedule = hand_schedule(defaults[SCHEDULED], 0.3, 2.0)
    outcomes = scheduled_outcomes(data, schedule)
    settings = TuneSettings(method="heuristic", closed=True)
    request = with_closed(DesignRequest(DESIGNED, data[DESIGNED], settings), None, outcomes, data)
    loops = request.closed
    assert dict(loops.designs) == {SCHEDULED: defaults[SCHEDULED], 2: defaults[2]}
    assert dict(loops.schedules) == {SCHEDULED: schedule}
    outcome = run_design(request)
    matrix = coupled.bundled_matrix()
    others = {k: c for k, c in defaults.items() if k != DESIGNED}
    ref = effective_by_hand(matrix, DESIGNED, others, SCHEDULED, schedule)
    assert outcome.data is effective.effective_data(matrix, DESIGNED, {**others, SCHEDULED: schedule})
    for a, b in zip(outcome.data.configs, ref.configs):
        np.testing.assert_array_equal(a.response, b.response)
    assert outcome.closed_notes == [] and "theta" not in status_markdown(outcome)


def test_matrix_data_without_theta_close_the_fixed_design_and_the_status_says_so():
    from fjrtune.app.design_service import with_closed
    from fjrtune.app.gui_render import status_markdown
    from fjrtune.robot.coupled_design import arm_matrix
    from fjrtune.solver.frf_matrix import FRFMatrixData

    cfgs = coupled.bundled_matrix().configs[:2]
    matrix = arm_matrix(FRFMatrixData.from_arrays([c.freq_hz for c in cfgs], [c.response for c in cfgs],
                                                  names=[c.name for c in cfgs], source="small.csv"))
    assert all(cfg.theta is None for cfg in matrix.configs)
    data = load_datasets()
    defaults = coupled.wait_defaults("heuristic")
    outcomes = scheduled_outcomes(data, hand_schedule(defaults[SCHEDULED], 0.3, 2.0))
    request = with_closed(DesignRequest(DESIGNED, data[DESIGNED], TuneSettings(method="heuristic", closed=True)), matrix,
                          outcomes, data)
    outcome = run_design(request)  # no traceback: designed on the plant with joint 1's fixed design closed
    fixed = effective.effective_data(matrix, DESIGNED, {k: c for k, c in defaults.items() if k != DESIGNED})
    assert outcome.data is fixed
    line = ("joint 1 closed with its fixed design, not its schedule: the matrix data carry no theta (none on p1, p2); "
            "give each configuration a '# theta.<config>:' line of the 7 joints' values (docs/formats.md)")
    assert outcome.closed_notes == [line] and line in outcome.warnings
    status = status_markdown(outcome)
    assert "**1 warning**" in status and status.count("joint 1 closed with its fixed design") == 1
    # with theta on the same configurations the schedule closes it again
    assert effective.closing_notes(DESIGNED, request.closed, coupled.bundled_matrix()) == []


def test_a_tab_s_scheduled_joint_closes_with_its_drive_schedule_when_another_is_designed_closed():
    # the tab as the dashboard holds it (real outcomes, no stand-ins): joint 1 on an affine
    # schedule designed on its own FRF, then joint 3 designed with the other joints closed
    # (heuristic: its defaults, ~2 s, close the joints the tab has not designed)
    from fjrtune.app.design_service import with_closed

    data = load_datasets()
    state = SessionState({SCHEDULED: data[SCHEDULED], DESIGNED: data[DESIGNED]}, SCHEDULED, closed_joints=ARM,
                         matrix_names=coupled.bundled_matrix().names)
    assert state.accept(run_design(state.update_settings(replace(state.settings[SCHEDULED], method="fjrtune", closed=False,
                                                                 schedule="affine"))))
    scheduled = state.outcomes[SCHEDULED]
    assert scheduled.schedule is not None, scheduled.scheduled.result.diagnosis
    state.select_joint(DESIGNED)
    request = state.update_settings(replace(state.settings[DESIGNED], method="heuristic", closed=True))
    request = with_closed(request, None, dict(state.outcomes), dict(state.datasets))
    assert dict(request.closed.schedules) == {SCHEDULED: scheduled.scheduled.discrete}
    assert request.closed.designs[SCHEDULED] is scheduled.design.discrete  # kept for data without theta
    outcome = run_design(request)
    matrix = coupled.bundled_matrix()
    others = {k: c for k, c in coupled.wait_defaults("heuristic").items() if k not in (DESIGNED, SCHEDULED)}
    drive = scheduled.scheduled.discrete
    assert outcome.data is effective.effective_data(matrix, DESIGNED, {**others, SCHEDULED: drive})
    ref = effective_by_hand(matrix, DESIGNED, others, SCHEDULED, drive)
    for a, b in zip(outcome.data.configs, ref.configs):
        np.testing.assert_array_equal(a.response, b.response)
    # not the plant with joint 1's fixed design
    fixed = effective.effective_data(matrix, DESIGNED, {**others, SCHEDULED: scheduled.design.discrete})
    assert fixed is not outcome.data
    assert max(np.max(np.abs(a.response / b.response - 1)) for a, b in zip(outcome.data.configs, fixed.configs)) > 1e-3
    assert outcome.closed_notes == []
