"""Dashboard state without a browser: settings, real designs, stale outcomes, cache, data loading."""

import dataclasses
import html
import re
import threading

import numpy as np
import pytest

from fjrtune.app.datasets import load_datasets
from fjrtune.app.design_service import DesignCache, run_design
from fjrtune.app.settings import TuneSettings
from fjrtune.app.state import SessionState
from fjrtune.solver.cancel import Cancelled
from fjrtune.solver.frf import FRFData
from fjrtune.solver.plants import benchmark_family


@pytest.fixture(scope="module")
def joint1() -> FRFData:
    """The bundled joint 1 (the quickest to design), or the generated benchmark joint before it is bundled."""
    data = load_datasets()
    return data.get(1) or next(iter(data.values()))


def test_impossible_spec_is_refused_and_the_previous_settings_stay(joint1):
    state = SessionState({1: joint1})
    before = state.settings[1]
    with pytest.raises(ValueError, match="no valid margin circle"):
        state.update_settings(dataclasses.replace(before, gm=1.2, pm_deg=60.0))
    assert state.settings[1] == before
    with pytest.raises(ValueError, match="method 'magic'"):
        TuneSettings(method="magic")


def test_real_design_with_compare_overlay(joint1):
    cache = DesignCache()
    state = SessionState({1: joint1}, joint=1)
    request = state.update_settings(TuneSettings(compare=True))
    outcome = run_design(request, cache)
    assert state.accept(outcome)
    curves = outcome.curves
    assert list(curves)[0] == "fjrtune"
    assert set(curves) | {n.split("'")[1] for n in outcome.notes} == {"fjrtune", "model", "heuristic"}
    for analyses in curves.values():
        assert [a.name for a in analyses] == joint1.names
    assert outcome.zetas["fjrtune"] > 0
    assert len(outcome.history) >= 1
    # the synthesized controller meets the margin circle on every configuration
    assert all(a.circle_distance >= -1e-6 for a in curves["fjrtune"])
    gains = outcome.gains().to_dict()
    assert gains["frf"]["source"] == joint1.source and gains["frf"]["joint"] == 1
    assert gains["discrete"]["ts"] == 0.001
    # the same request again comes from the cache: the very same design objects
    again = run_design(request, cache)
    assert again.design is outcome.design
    assert not outcome.cached and outcome.timing() == f"designed in {outcome.seconds:.2f} s"
    assert again.cached and again.timing() == f"from the cache (designed in {outcome.design.seconds:.2f} s)"
    assert all(again.baselines[m] is outcome.baselines[m] for m in outcome.baselines)


def test_a_search_previews_each_design_and_only_finished_ones_are_kept(joint1):
    # the worker draws each of the search's designs first as a preview (before its drive's
    # controller is made), then finished; the tab keeps the finished ones only
    state = SessionState({1: joint1}, joint=1)
    seen = []
    outcome = run_design(state.update_settings(TuneSettings(mt=1.45)), DesignCache(), progress=seen.append)
    assert seen and [o.preview for o in seen] == [True, False] * (len(seen) // 2)
    for preview, finished in zip(seen[::2], seen[1::2]):
        assert preview.design.controller is finished.design.controller and not finished.final
        assert preview.design.discrete is None and finished.design.discrete is not None
        kept = state.outcome  # None, or the last finished one
        assert not state.accept(preview) and state.outcome is kept
        assert state.accept(finished) and state.outcome is finished
    assert state.accept(outcome) and not outcome.preview
    # drawn as any design, the drive's controller said to be in the making
    from fjrtune.app.gui_render import render_design

    view = render_design(seen[0])
    assert "being made from this design" in view.status and "searching" in view.status
    assert "C(z), the drive" not in view.controller.to_json() and "C(z), the drive" in render_design(seen[1]).controller.to_json()


def test_outcomes_for_stale_settings_or_replaced_data_are_not_kept(joint1):
    state = SessionState({1: joint1}, joint=1)
    old = run_design(state.update_settings(TuneSettings(mt=1.5)))
    state.update_settings(TuneSettings(mt=1.6))  # the user moved on before it finished
    assert not state.accept(old)
    assert state.outcome is None
    current = run_design(state.request())
    assert state.accept(current)
    _, other = benchmark_family(n_freq=60)
    state.replace_data(1, other.with_source("upload.csv"))
    assert not state.accept(current)  # designed on the data that was replaced
    assert state.frf.source == "upload.csv" and state.config == other.names[0]
    assert state.missing_joints() == [1]


def test_cache_is_keyed_by_data_identity_and_settings():
    cache = DesignCache(size=2)
    _, a = benchmark_family(n_freq=20)
    b = FRFData(a.configs, a.metadata, a.source)  # equal content, another object
    key = TuneSettings().design_key("heuristic")
    cache.put(a, key, "design-a")
    assert cache.get(a, key) == "design-a"
    assert cache.get(b, key) is None
    assert cache.get(a, TuneSettings(mt=2.0).design_key("heuristic")) is None
    cache.put(b, key, "design-b")
    cache.put(b, TuneSettings(mt=2.0).design_key("heuristic"), "design-c")
    assert cache.get(a, key) is None  # least recently used went out


def test_load_datasets_takes_a_file_for_its_joint(tmp_path):
    _, frf = benchmark_family(n_freq=30)
    path = tmp_path / "my_joint2.csv"
    FRFData(frf.configs, {"joint": "2"}, None).to_csv(path)
    data = load_datasets([path])
    assert data[2].source == "my_joint2.csv"
    np.testing.assert_array_equal(data[2].configs[0].response, frf.configs[0].response)
    bad = tmp_path / "bad.csv"
    bad.write_text("config,freq_hz,re,im\nc,1.0,1.0\n")
    with pytest.raises(ValueError, match="bad.csv"):
        load_datasets([bad])


def test_a_cancelled_design_raises_and_caches_nothing(joint1):
    cache = DesignCache()
    request = SessionState({1: joint1}, joint=1).request()
    cancel = threading.Event()
    cancel.set()  # a tab that closed before its design began
    with pytest.raises(Cancelled):
        run_design(request, cache, cancel=cancel)
    assert cache.get(joint1, request.settings.design_key("fjrtune")) is None


def test_a_tab_starts_the_bundled_arm_at_the_robot_s_spec_and_other_data_at_the_margins_alone(joint1):
    from fjrtune.app.settings import (alpha_from_control, alpha_to_control, default_settings, stiffness_from_control,
                                   stiffness_to_control)
    from fjrtune.robot.controllers import robot_spec

    data = load_datasets()
    state = SessionState(data)
    for j, frf in data.items():
        s, robot = state.settings[j], robot_spec(j)
        assert s == dataclasses.replace(default_settings(j, frf), closed=False)
        assert (s.gm, s.pm_deg, s.mt, s.n) == (robot.gm, robot.pm_deg, robot.mt, robot.n)
        # alpha = 10 mrad / torque limit on the control's 0.01-in-log10 grid, tau on its 0.5 ms grid
        assert s.alpha == pytest.approx(robot.alpha, rel=0.012) and s.alpha > 0
        assert s.tau_s == pytest.approx(0.004, abs=1e-15) and abs(s.tau_s - robot.tau_s) < 0.00025
        # the control shows log10 alpha and gives back exactly the settings' alpha
        assert alpha_from_control(alpha_to_control(s.alpha)) == s.alpha
        # K as the robot sets it, on the control's 0.01-in-log10 grid at or below it (10 ** 0.01:
        # within 2.3 %, never stricter than what the arm's default controllers are designed for), or off
        if robot.stiffness > 0:
            assert robot.stiffness / 10 ** 0.01 < s.stiffness <= robot.stiffness
        else:
            assert s.stiffness == 0.0
        assert stiffness_from_control(stiffness_to_control(s.stiffness)) == s.stiffness
    # the same numbers read from a file are another's data: its drive is unknown, no alpha, no roll-off
    copy = FRFData.from_text(joint1.to_text(), source="upload.csv")
    assert default_settings(1, copy) == TuneSettings()
    # the control's leftmost position switches the bound off
    assert alpha_from_control(-6.0) == 0.0 and alpha_to_control(0.0) == -6.0
    assert alpha_from_control(-2.0) == pytest.approx(0.01, rel=1e-12)
    # values no slider of the page can send: a clear error (10 ** 400 overflowed), not a number
    for bad in (400.0, 0.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="outside the control's range"):
            alpha_from_control(bad)


def test_the_stiffness_control_is_log10_k_exact_on_its_grid_and_off_at_the_left():
    from fjrtune.app.settings import (STIFFNESS_LOG10_STEP, STIFFNESS_MAX_LOG10, STIFFNESS_OFF_LOG10, stiffness_from_control,
                                   stiffness_to_control)

    # the slider: log10 K from off (-1) to 1e5 Nm/rad in 0.01 steps, covering 1 to 1e5 Nm/rad
    assert (STIFFNESS_OFF_LOG10, STIFFNESS_MAX_LOG10, STIFFNESS_LOG10_STEP) == (-1.0, 5.0, 0.01)
    assert stiffness_from_control(STIFFNESS_OFF_LOG10) == 0.0 and stiffness_to_control(0.0) == STIFFNESS_OFF_LOG10
    # every position of the slider (as the page sends it, float noise and all) gives a K whose
    # position is that one again, and the same K again: settings and page never drift apart
    steps = round((STIFFNESS_MAX_LOG10 - STIFFNESS_OFF_LOG10) / STIFFNESS_LOG10_STEP)
    for k in range(1, steps + 1):
        value = round(STIFFNESS_OFF_LOG10 + k * STIFFNESS_LOG10_STEP, 6)
        stiffness = stiffness_from_control(value)
        assert stiffness > 0
        assert stiffness_to_control(stiffness) == value
        assert stiffness_from_control(stiffness_to_control(stiffness)) == stiffness
        assert stiffness_from_control(STIFFNESS_OFF_LOG10 + k * STIFFNESS_LOG10_STEP) == stiffness
    # known answers: 10 ** log10 K
    assert stiffness_from_control(0.0) == 1.0
    assert stiffness_from_control(2.0) == pytest.approx(100.0, rel=1e-15)
    assert stiffness_from_control(5.0) == pytest.approx(1e5, rel=1e-15)
    assert stiffness_to_control(500.0) == round(np.log10(500.0), 6)


def test_the_stiffness_control_refuses_values_outside_its_range():
    from fjrtune.app.settings import stiffness_from_control, stiffness_to_control

    # positions no slider of the page can send: a clear error, not a K (10 ** 400 would overflow)
    for bad in (400.0, 5.01, -1.01, -7.0, float("nan"), float("inf"), float("-inf")):
        with pytest.raises(ValueError, match="outside the control's range"):
            stiffness_from_control(bad)
    # a K the control cannot show: above its top, or so small it would read as off
    for bad in (2e5, 1e12, 0.1, 1e-3):
        with pytest.raises(ValueError, match="outside the control's range"):
            stiffness_to_control(bad)
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="must be >= 0"):
            stiffness_to_control(bad)


def test_the_settings_carry_the_stiffness_into_the_spec_the_design_and_the_gains(joint1):
    assert TuneSettings().stiffness == 0.0 and TuneSettings().spec().stiffness == 0.0  # off unless set
    settings = TuneSettings(stiffness=10.0)
    assert settings.spec().stiffness == 10.0
    assert settings.design_key("fjrtune") != TuneSettings().design_key("fjrtune")  # another design, not the cached one
    with pytest.raises(ValueError, match="stiffness"):
        TuneSettings(stiffness=-1.0).spec()
    state = SessionState({1: joint1}, joint=1)
    outcome = run_design(state.update_settings(dataclasses.replace(state.settings[1], stiffness=10.0)))
    assert state.accept(outcome)
    assert outcome.design.options.spec.stiffness == 10.0
    # the design meets it: 1/|G S| >= K on every configuration (the table's "K min")
    assert all(a.min_stiffness >= 10.0 * (1 - 1e-6) for a in outcome.curves["fjrtune"])
    assert outcome.gains().to_dict()["spec"]["stiffness"] == 10.0  # the export says what was designed for


def test_status_line_shows_the_synthesis_warnings_escaped(joint1):
    from fjrtune.app.gui_render import status_markdown

    state = SessionState({1: joint1}, joint=1)
    outcome = run_design(state.update_settings(TuneSettings()))
    assert outcome.warnings == list(outcome.design.synthesis.warnings)
    assert status_markdown(outcome).count("**warning:**") == len(outcome.warnings)
    # a warning names configurations from the data file: shown literally, never as markup
    hostile = "configuration '<img src=x onerror=alert(1)>': |T| = 1.4 > M_t"
    synthesis = dataclasses.replace(outcome.design.synthesis, warnings=["first", hostile])
    warned = dataclasses.replace(outcome, design=dataclasses.replace(outcome.design, synthesis=synthesis))
    assert warned.warnings == ["first", hostile]
    text = status_markdown(warned)
    assert "<img" not in text and "'" not in text.split("**warning:**", 1)[1]
    # the warnings are in the status's collapsed Details (issue 20 item 7), one item each
    assert html.unescape(text).endswith("- **warning:** first\n- **warning:** " + hostile + "\n\n</details>")
    assert text.startswith(f"**fjrtune** · joint 1 · ζ = {outcome.zetas['fjrtune']:.4g} rad/s")


def test_the_settings_take_the_spec_fields_and_defaults_from_spec():
    from fjrtune.app.settings import SPEC_CONTROLS
    from fjrtune.solver.specs import Spec

    spec_fields = [f.name for f in dataclasses.fields(Spec)]
    # the spec's own fields, in its order, then the structure and the UI's choices
    assert [f.name for f in dataclasses.fields(TuneSettings)][:len(spec_fields)] == spec_fields
    assert TuneSettings().spec() == Spec() and type(TuneSettings().spec()) is Spec
    # one control per spec field
    assert sorted(c.field for c in SPEC_CONTROLS) == sorted(spec_fields)
    settings = TuneSettings(order=3, method="model").with_spec(Spec(gm=2.5, mt=1.4))
    assert (settings.gm, settings.mt, settings.order, settings.method) == (2.5, 1.4, 3, "model")


# --- issue 20: the dashboard for a user's own robot --------------------------------------------


def test_an_upload_starts_from_the_margins_alone_and_the_bundled_joints_keep_the_robot_s_spec():
    # Issue 20, item 2: an upload kept the Panda joint's alpha, roll-off and stiffness (only Reset
    # spec cleared them), although docs/dashboard.md says other data start at the margins alone.
    from fjrtune.app.settings import default_settings
    from fjrtune.solver.specs import Spec

    data = load_datasets()
    state = SessionState(data, 3)
    before = state.settings[3]
    assert before.alpha > 0 and before.tau_s > 0 and before.stiffness > 0  # the robot's spec of joint 3
    # the user's own structure and method stay with the joint; their spec moves do not
    state.update_settings(dataclasses.replace(before, gm=2.5, order=3, method="model", compare=True))
    state.replace_data(3, data[3].with_source("mine.csv"))
    s = state.settings[3]
    assert s.spec() == Spec()  # Spec's defaults: the margins, no alpha, no stiffness, no roll-off
    assert (s.alpha, s.tau_s, s.stiffness) == (0.0, 0.0, 0.0)
    assert (s.order, s.method, s.compare, s.closed) == (3, "model", True, False)
    assert state.request().settings == s  # the design asked for is on that spec
    for j in (1, 2, 4, 5, 6, 7):  # the bundled joints keep theirs
        assert state.settings[j] == default_settings(j, data[j])
        assert state.settings[j].alpha > 0
    state.select_joint(5)
    assert state.settings[5].spec() == default_settings(5, data[5]).spec() != Spec()


def test_a_refused_upload_is_said_in_the_data_panel_with_its_names_escaped():
    # Issue 20, item 3: the refusal stays in the Data panel (gui_data.refusal_markdown) until the
    # next upload; a file name with markup shows as text
    from fjrtune.app.gui_data import refusal, refusal_markdown

    title, text = refusal("<b>x</b>.csv", ValueError("FRF file '<b>x</b>.csv', line 7: bad number"), "data")
    assert title == "Upload refused: <b>x</b>.csv"
    assert text == "FRF file '<b>x</b>.csv', line 7: bad number. The previous data stays active."
    shown = refusal_markdown((title, text))
    assert "<b>x" not in shown and "Upload refused" in shown
    assert html.unescape(shown).endswith(f"**{title}**: {text}</span>")
    assert refusal_markdown(None) == ""


def _without_theta(frf: FRFData) -> FRFData:
    """``frf`` with no configuration's theta (as data from a CSV without the theta column)."""
    return FRFData(tuple(dataclasses.replace(c, theta=None) for c in frf.configs), dict(frf.metadata), "no_theta.csv")


def test_the_schedule_setting_is_checked():
    assert TuneSettings().schedule == "off" and TuneSettings().schedule_degree == 0
    assert TuneSettings(schedule="quadratic").schedule_degree == 2
    with pytest.raises(ValueError, match="schedule 'cubic' must be one of off, affine, quadratic"):
        TuneSettings(schedule="cubic")
    with pytest.raises(ValueError, match="method 'model' has none"):
        TuneSettings(schedule="affine", method="model")
    with pytest.raises(ValueError, match="turn 'other joints closed' off"):
        TuneSettings(schedule="affine", closed=True)


def test_a_schedule_on_data_without_theta_is_refused_and_the_previous_settings_stay(joint1):
    state = SessionState({1: _without_theta(joint1)})
    before = state.settings[1]
    with pytest.raises(ValueError, match="no affine schedule for joint 1's data: .*have no theta"):
        state.update_settings(dataclasses.replace(before, schedule="affine"))
    assert state.settings[1] == before


def test_new_data_turns_the_schedule_off(joint1):
    state = SessionState({1: joint1})
    state.update_settings(dataclasses.replace(state.settings[1], closed=False, schedule="affine"))
    state.replace_data(1, _without_theta(joint1))
    assert state.settings[1].schedule == "off"


def test_a_scheduled_design_is_the_solvers_with_each_configuration_s_frozen_controller(joint1, monkeypatch):
    from fjrtune.app.gui_render import render_design
    from fjrtune.solver import scheduled_design
    from fjrtune.solver.scheduled_design import design_scheduled

    state = SessionState({1: joint1})
    settings = dataclasses.replace(state.settings[1], closed=False, schedule="affine")
    outcome = run_design(state.update_settings(settings), cache=DesignCache())
    # the reference: the solver's scheduled design run directly on the same options, from the same
    # fixed design (a second multi-start may end elsewhere: which start wins depends on the
    # machine's load, and a fresh clone's run at load 10 gave zetas 1e-5 apart); the schedule's
    # descent from a given fixed design is deterministic
    options = settings.options("fjrtune", outcome.design.options.min_zero_hz)
    assert outcome.design.options == options  # the dashboard asked the solver for these options

    def same_fixed(frf, opts, cancel=None):
        assert frf is joint1 and opts == options
        return outcome.design

    monkeypatch.setattr(scheduled_design, "design", same_fixed)
    direct = design_scheduled(joint1, options, 1)
    assert outcome.schedule is not None and direct.result.controller is not None
    np.testing.assert_allclose(outcome.scheduled.result.zetas, direct.result.zetas, rtol=1e-9)
    assert outcome.design is outcome.scheduled.fixed
    # the active curves are each configuration's with its own frozen controller, not the fixed design's
    (active,) = outcome.curves.values()
    assert active == list(outcome.scheduled.result.analysis)
    for a, cfg in zip(active, joint1.configs):
        assert a.name == cfg.name
    for a, cfg in zip(active, joint1.configs):  # L = G C(theta_i) with configuration i's own C
        np.testing.assert_allclose(a.C, outcome.schedule.at(cfg.theta).evaluate(2 * np.pi * a.freq_hz), rtol=1e-9)
        np.testing.assert_allclose(a.L, a.G * a.C, rtol=1e-9)
    assert outcome.zetas["fjrtune"] == pytest.approx(min(direct.result.zetas), rel=1e-9)
    # the gains file has the scheduled block and every configuration's zeta
    gains = outcome.gains()
    assert gains.scheduled["degree"] == 1 and gains.scheduled["theta_range"] == list(outcome.schedule.theta_range)
    assert [c["zeta_rad_s"] for c in gains.achieved["configs"]] == pytest.approx(direct.result.zetas, rel=1e-9)
    view = render_design(outcome)
    shown = [float(v) for v in re.findall(r"class='fjrtune-zeta-scheduled' data-zeta='([^']+)'", view.schedule_table)]
    assert shown == pytest.approx(direct.result.zetas, rel=1e-12)
    assert "affine schedule" in view.status
