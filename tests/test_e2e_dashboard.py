"""End-to-end: the dashboard in real headless Chromium (Debian's chromium, driven by Playwright).

The server runs in this process on a free loopback port; the browser talks to it over the
websocket like a user's. Real synthesis throughout. Most tests use a dashboard without the 3D
arm (``--no-robot``), which headless Chromium would render in software on every change; the
README screenshot and the drumming replay use one with the arm, last.

The helpers (waiting, reading and operating the page) are in :mod:`e2e`, the fixtures in
conftest.py.
"""

from __future__ import annotations

import html
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

from playwright.sync_api import expect  # noqa: E402

from e2e import (  # noqa: E402 - the browser tests' helpers
    VIEWPORT, click_slider, colourful, db, dismiss_webgl_notice, js_number, needs_chromium, notification, open_tab, page_errors,
    page_value, shown_traces, slider, slider_aim, small_upload, table_text, wait_first_trace, wait_until,
)
from fjrtune.app.plots import _label  # noqa: E402

pytestmark = needs_chromium


# --- tests ------------------------------------------------------------------------------------


def test_page_shows_data_plots_and_table(page):
    session = page.session
    outcome = session.state.outcome
    # a new tab designs on the effective plant: the matrix data's configurations, box ticked
    assert session.state.settings[session.state.joint].closed
    names = session.state.names
    assert outcome.data.names == names
    data_text = page.get_by_text("configurations:").first.inner_text()
    assert "Effective plant" in data_text
    for name in names:
        assert name in data_text
    expect(page.get_by_role("checkbox", name="other joints closed")).to_be_checked()
    text = table_text(page)
    for name in names:
        assert name in text
    # the browser plots the design's own numbers: |L| and arg L of every configuration, L on the
    # Nyquist plane with the margin circle, and |T| up to the peak the table reports
    method = outcome.request.settings.method
    analyses = outcome.curves[method]
    first = _label(method, analyses[0])  # the legend text as sent (names escaped)
    wait_first_trace(page, "Bode L", list(db(analyses[0].L)), same=True)  # the design's draw has arrived
    bode = shown_traces(page, "Bode L", first)
    assert [html.unescape(t["name"]) for t in bode[::2]] == [f"{method}: {a.name} (θ = {a.theta:.3g} kg m²)" for a in analyses]
    assert len(bode) == 2 * len(analyses)
    for k, a in enumerate(analyses):
        np.testing.assert_allclose(bode[2 * k]["x"], a.freq_hz, rtol=1e-12)
        np.testing.assert_allclose(bode[2 * k]["y"], db(a.L), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(bode[2 * k + 1]["y"], np.degrees(np.unwrap(np.angle(a.L))), rtol=1e-9, atol=1e-9)
    nyquist = shown_traces(page, "Nyquist", first)
    spec = outcome.request.settings.spec()
    circle = np.array(nyquist[0]["x"]) + 1j * np.array(nyquist[0]["y"])
    np.testing.assert_allclose(np.abs(circle + spec.sigma), spec.r_m, rtol=1e-9)  # centre -sigma, radius r_m
    np.testing.assert_allclose(nyquist[1]["x"], analyses[0].L.real, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(nyquist[1]["y"], analyses[0].L.imag, rtol=1e-9, atol=1e-12)
    closed = shown_traces(page, "S T U", first)
    t_rows = closed[1::3][: len(analyses)]  # per configuration: S, T, U
    np.testing.assert_allclose([max(t["y"]) for t in t_rows], [db(a.peak_t) for a in analyses], rtol=1e-9)


def test_margins_and_coupled_tables_say_which_controller_and_explain_the_phase_margin(page):
    # issue 20 item 4: the Margins tab (continuous design C(s)) and the Coupled tab (the drive's
    # C(z)) differ a little; each says which it is. PM is the crossover's; other crossings of
    # |L| = 1 (where a stable loop can show a negative PM) are listed with the note.
    from fjrtune.app.plots import COUPLED_CAPTION, PM_NOTE, _fmt, main_phase_margin

    session = page.session
    wait_until(lambda: not session.worker.busy, 180, "the tab to be idle")
    outcome = session.state.outcome
    analyses = outcome.curves[outcome.request.settings.method]
    margins = page.locator("#fjrtune-margins")
    table_text(page)
    expect(margins).to_contain_text("The continuous design C(s)")
    expect(margins).to_contain_text("drive's controller C(z)")
    headers = page.locator("#fjrtune-margins th").all_inner_texts()
    assert "θ [kg m²]" in headers and "max|U| [Nm/rad]" in headers
    shown = table_column(page, "PM [deg]")
    for cell, a in zip(shown, analyses):
        pm, others = main_phase_margin(a)
        assert cell.startswith(_fmt(pm)), (cell, pm)
        if any(p < 0 for _, p in others):
            expect(margins).to_contain_text(PM_NOTE[:40])
    # the table fits its panel: the last column is not cut off
    scroll, client = page.eval_on_selector("#fjrtune-margins", "e => [e.scrollWidth, e.clientWidth]")
    assert scroll <= client + 1, (scroll, client)
    # the Coupled tab's rows are the drive's controller
    wait_until(lambda: session.coupled is not None and not session.coupled_worker.busy, 120, "the whole-arm verdict")
    page.get_by_role("tab", name="Coupled").click()
    expect(page.locator("#fjrtune-coupled-margins")).to_contain_text(COUPLED_CAPTION[:60], timeout=30_000)


def test_bode_c_shows_the_continuous_design_and_the_drives_controller(page):
    session = page.session
    wait_until(lambda: not session.worker.busy, 180, "the tab to be idle")
    design = session.state.outcome.design
    traces = shown_traces(page, "Bode C", "C(s), as designed")
    assert len(traces) == 4
    for k, controller in ((0, design.controller), (2, design.discrete)):
        f = np.array(traces[k]["x"])
        np.testing.assert_allclose(traces[k]["y"], db(controller.evaluate(2 * np.pi * f)), rtol=1e-9, atol=1e-9)
    assert html.unescape(traces[2]["name"]).startswith("C(z), the drive's (")
    assert max(traces[2]["x"]) < 0.5 / design.discrete.ts_s  # up to the drive's Nyquist frequency


def test_status_is_short_marks_a_search_in_progress_and_has_details_on_demand(page):
    # issue 20 item 7: one short line; "searching… best so far" while the multi-start goes on;
    # the time, the data, the drive's controller and the warnings behind "Details"
    session = page.session
    joint = session.state.joint
    wait_until(lambda: not session.worker.busy, 180, "the tab to be idle")
    shown = []
    show = session.show

    def recording(view):
        shown.append(view.status)
        return show(view)

    session.show = recording
    try:
        click_slider(page, "g_m", 2.45)  # a spec not designed before: a search with early answers
        wait_until(lambda: session.state.settings[joint].gm == pytest.approx(2.45, abs=0.03), 10, "the slider value")
        wait_until(lambda: not session.worker.busy and session.state.outcome.request.settings.gm == session.state.settings[joint].gm,
                   180, "the redesign")
    finally:
        del session.show
    heads = [s.split("<details>")[0] for s in shown]
    assert heads and "searching" not in heads[-1]
    if not session.state.outcome.cached:
        assert any("searching… best so far" in h for h in heads[:-1]), heads
    z = session.state.outcome.zetas[session.state.outcome.request.settings.method]
    line = page.locator("p:visible", has_text=f"joint {joint} · ζ = {z:.4g} rad/s").first
    expect(line).to_be_visible(timeout=20_000)
    assert len(line.inner_text()) < 90 and line.inner_text().count(f"{z:.4g}") == 1
    details = status_details(page)
    expect(details).to_contain_text("designed on")
    expect(details.get_by_text("the drive's controller C(z)")).to_be_visible()
    page.get_by_role("button", name="Reset spec").click()
    wait_until(lambda: session.state.settings[joint].gm == pytest.approx(2.0) and not session.worker.busy, 60, "the reset")


def test_the_zeta_axis_spans_a_sensible_range(page):
    from fjrtune.app.plots import zeta_axis_range

    session = page.session
    wait_until(lambda: not session.worker.busy, 180, "the tab to be idle")
    zetas = [r.zeta_rad_s for r in session.state.outcome.history]
    page.get_by_role("tab", name="Margins").click()
    shown = page.wait_for_function(
        """() => { const gd = Array.from(document.querySelectorAll('.js-plotly-plot')).find(g => g.offsetParent !== null
              && g.layout && g.layout.yaxis && g.layout.yaxis.title && g.layout.yaxis.title.text === 'ζ [rad/s]');
           return gd && gd._fullLayout.yaxis.range; }""", timeout=30_000).json_value()
    expected = zeta_axis_range(zetas)
    if expected is not None:
        np.testing.assert_allclose(shown, expected, rtol=1e-9)
        assert shown[1] - shown[0] >= 0.04 * max(abs(v) for v in zetas) - 1e-9


def test_without_the_robot_the_plots_take_the_width(page, tmp_path):
    from fjrtune.app.gui_layout import CANVAS_LEFT_PX, PLOT_PANEL_WIDTH_PX

    page.get_by_role("tab", name="Bode L").click()
    page.wait_for_function(f"() => {{ const c = document.querySelector('canvas'); return c && c.getBoundingClientRect().width < {CANVAS_LEFT_PX + 40}; }}",
                           timeout=30_000)
    box = page.locator(".js-plotly-plot:visible").first.bounding_box()
    assert box["width"] > PLOT_PANEL_WIDTH_PX + 100, box
    # up to the floating control panel, not under it
    controls = page.get_by_text("Upload FRF CSV").first.bounding_box()
    assert box["x"] + box["width"] < controls["x"], (box, controls)
    target = Path(os.environ.get("FJRTUNE_SCREENSHOT_DIR", tmp_path))
    target.mkdir(parents=True, exist_ok=True)
    dismiss_webgl_notice(page)  # it would cover the controls' top in the picture
    page.screenshot(path=str(target / f"{VIEWPORT['width']}x{VIEWPORT['height']}-no-robot.png"))
    assert box["height"] < VIEWPORT["height"] * 1.1, box  # the aspect follows: not taller than before
    assert slider(page, "g_m")[1].bounding_box()["width"] > 100  # the controls keep their width


def test_an_overshot_plot_width_is_taken_back_and_the_controls_keep_their_width(page):
    # A measurement of the page before its layout (under load) once widened the plots so far that
    # viser squeezed the control panel: a 22 px slider, whose clicks set other values. The 3D
    # view then sits at viser's minimum width, and the plots go back and measure again.
    from fjrtune.app.gui_layout import CANVAS_LEFT_PX, CANVAS_SQUEEZED_PX

    session = page.session
    before = session._width_px
    session.layout_settled.clear()
    session._width_steps = 0
    session.ui.call(session._set_plot_width, before + 2000.0)
    wait_until(session.layout_settled.is_set, 60, "the layout to settle again")
    page.wait_for_function(f"() => {{ const c = document.querySelector('canvas'); const w = c && c.getBoundingClientRect().width;"
                           f" return w >= {CANVAS_SQUEEZED_PX} && w < {CANVAS_LEFT_PX + 41}; }}", timeout=30_000)
    assert session._width_px == pytest.approx(before, abs=41)
    assert slider(page, "g_m")[1].bounding_box()["width"] > 100


def test_moving_a_slider_updates_plots_and_table(page):
    from fjrtune.app.gui_render import render_design

    session = page.session
    before_table = table_text(page)
    before_bode = shown_traces(page, "Bode L")
    before_controller = session.state.outcome.design.controller
    before_draws = session.draws
    click_slider(page, "g_m", 2.2)
    wait_until(lambda: session.state.settings[session.state.joint].gm == pytest.approx(2.2), 10, "the slider value on the server")
    wait_until(lambda: session.draws > before_draws and not session.worker.busy, 180, "the redesign")
    wait_until(lambda: table_text(page) != before_table, 20, "the table to change")
    outcome = session.state.outcome
    assert outcome.request.settings.gm == pytest.approx(2.2)
    # the page's Bode L is the new design's. That may be the controller shown before: the joint's
    # coupled-aware default, carried over when it meets g_m 2.2 and beats the redesign on this plant,
    # which the multi-start's redesign may not (where its search ends depends on the machine's load)
    new_bode = [float(v) for v in render_design(outcome).loop.data[0]["y"]]
    controller = outcome.design.controller
    same_controller = (np.array_equal(controller.num, before_controller.num) and np.array_equal(controller.den, before_controller.den))
    assert np.allclose(new_bode, before_bode[0]["y"], rtol=1e-9, atol=0.0) == same_controller
    wait_first_trace(page, "Bode L", new_bode, same=True)
    # Reset spec puts the sliders back to the defaults and shows that design again (from the cache).
    before_draws = session.draws
    page.get_by_role("button", name="Reset spec").click()
    wait_until(lambda: session.draws > before_draws and not session.worker.busy, 60, "the reset design")
    assert session.state.outcome.request.settings.gm == pytest.approx(2.0)
    assert session.gm.value == pytest.approx(2.0)
    expect(status_details(page)).to_contain_text("from the cache", timeout=20_000)
    expect(slider(page, "g_m")[0]).to_have_attribute("aria-valuenow", "2")
    wait_first_trace(page, "Bode L", before_bode[0]["y"], same=True)


def status_details(pg):
    """The status line's "Details" (opened: they are collapsed until asked for)."""
    details = pg.locator("details", has=pg.locator("summary", has_text="Details")).first
    details.wait_for(state="attached", timeout=30_000)
    if details.get_attribute("open") is None:
        details.locator("summary").click()
    return details


def table_column(pg, header: str) -> list[str]:
    """The cells of the margins table's column ``header``, one per row, as the page shows them."""
    pg.get_by_role("tab", name="Margins").click()
    k = pg.locator("#fjrtune-margins th").all_inner_texts().index(header)
    return [row[k] for row in pg.eval_on_selector_all(
        "#fjrtune-margins tbody tr", "rows => rows.map(r => Array.from(r.cells, c => c.innerText.trim()))")]


def test_the_stiffness_slider_redesigns_for_k_and_the_table_shows_the_stiffness_reached(page):
    from fjrtune.app.plots import _fmt
    from fjrtune.app.settings import stiffness_to_control

    session = page.session
    joint = session.state.joint
    wait_until(lambda: not session.worker.busy, 180, "the tab to be idle")
    default = session.state.settings[joint].stiffness
    # about K = 100 Nm/rad (the click lands on the step under the mouse): on joint 1 a bound its
    # design without one (1/|G S| about 22 Nm/rad, at DC) does not meet, so the redesign stiffens it
    click_slider(page, "log₁₀ K [Nm/rad]", 2.0)
    wait_until(lambda: session.state.settings[joint].stiffness != default, 10, "the slider value on the server")
    stiffness = session.state.settings[joint].stiffness
    assert 10 ** 1.9 < stiffness < 10 ** 2.1
    assert page_value(page, "log₁₀ K [Nm/rad]") == pytest.approx(stiffness_to_control(stiffness), abs=1e-9)
    wait_until(lambda: not session.worker.busy and session.state.outcome.request.settings.stiffness == stiffness, 60, "the redesign")
    outcome = session.state.outcome
    assert outcome.design.options.spec.stiffness == stiffness
    analyses = outcome.curves[outcome.request.settings.method]
    assert all(a.min_stiffness >= stiffness * (1 - 1e-6) for a in analyses)
    # the page's table shows this design's 1/|G S| and where it is least (DC: w -> 0)
    shown = [_fmt(a.min_stiffness) for a in analyses]
    wait_until(lambda: table_column(page, "K min [Nm/rad]") == shown, 20, "the table of the redesign")
    assert all(float(v) >= stiffness * (1 - 5e-3) for v in shown)  # 3 significant digits
    at = table_column(page, "K at [Hz]")
    assert at == ["DC" if a.stiffness_freq_hz == 0.0 else _fmt(a.stiffness_freq_hz) for a in analyses]
    # Reset spec returns K to the joint's default too
    page.get_by_role("button", name="Reset spec").click()
    wait_until(lambda: not session.worker.busy and session.state.outcome.request.settings.stiffness == default, 60, "the reset design")
    expect(slider(page, "log₁₀ K [Nm/rad]")[0]).to_have_attribute("aria-valuenow", js_number(stiffness_to_control(default)))


SPEC_SLIDERS = {"g_m": ("gm", (2.0, 2.1)), "φ_m": ("pm_deg", (30.0, 31.0)), "M_t": ("mt", (1.6, 1.7))}


def test_rapid_clicks_across_sliders_end_where_page_design_and_export_agree(page, tmp_path):
    # viser's client sends all controls through one 50 ms throttle that keeps only the newest
    # message, so a move followed within 50 ms by another slider's is never sent; the server then
    # sends back the values it designed for, and 0.3 s after the last control message it received
    # (a dropped last move has no design after it). 50 clicks without waiting, alternating sliders.
    session = page.session
    joint = session.state.joint
    aims = {label: slider_aim(page, label) for label in SPEC_SLIDERS}
    rng = np.random.default_rng(3)
    labels = list(SPEC_SLIDERS)
    for k in range(50):
        label = labels[k % len(labels)]
        page.mouse.click(*aims[label](SPEC_SLIDERS[label][1][rng.integers(2)]))
    handles = {"g_m": session.gm, "φ_m": session.pm, "M_t": session.mt}

    def agreed():
        # the server has confirmed the values (no control message for CONFIRM_QUIET_S, no timer pending)
        if session.worker.busy or session.state.outcome is None or session._confirm_timer is not None:
            return False
        server = {label: float(h.value) for label, h in handles.items()}
        designed = session.state.outcome.request.settings
        if designed != session.state.settings[joint] or designed != session.settings_from_controls():
            return False
        return all(page_value(page, label) == pytest.approx(v, abs=1e-9) for label, v in server.items()) and server

    for _ in range(3):
        server = wait_until(agreed, 120, "the page, the server's controls and the design to agree")
        with page.expect_download(timeout=60_000) as info:
            page.get_by_role("button", name="Download gains").click()
        path = tmp_path / "gains.json"
        info.value.save_as(path)
        spec = json.loads(path.read_text())["spec"]
        # A move the page sent late (its main thread stalled past the quiet time under load)
        # arrives after the page showed the confirmed values, and wins: agree on it again.
        if {label: float(h.value) for label, h in handles.items()} == server:
            break
    else:
        raise AssertionError("the server's controls kept changing after the page, the server and the design agreed")
    for label, (key, _) in SPEC_SLIDERS.items():
        assert page_value(page, label) == pytest.approx(server[label], abs=1e-9), label
        assert spec[key] == pytest.approx(server[label], abs=1e-9), label
    page.get_by_role("button", name="Reset spec").click()
    wait_until(lambda: session.state.settings[joint].mt == pytest.approx(1.3) and not session.worker.busy, 60, "the reset")


def test_the_last_move_of_a_burst_on_one_slider_wins(page, tmp_path):
    # Issue "Hardening, round 2", item 8: in bursts of clicks ~90 ms apart the last move was
    # sometimes undone (page, design and export agreed on an older value). The server writes the
    # controls' values back only once no control message has come for CONFIRM_QUIET_S, reading
    # them on the event loop that applies the messages, so it never writes back a value older than
    # the newest move. The values repeat so that most designs come from the cache and finish
    # within a burst: each finished design used to send the values back mid-burst.
    session = page.session
    joint = session.state.joint
    received = []  # the g_m values the server applied, for the failure message
    session.gm.on_update(lambda _e: received.append(session.gm.value))
    rng = np.random.default_rng(8)
    values = (2.0, 2.2, 2.4)
    for burst in range(6):
        clicks = [float(v) for v in rng.choice(values, size=4 + burst % 2)]
        if clicks[-1] == session.gm.value:  # the last move must move the slider
            clicks.append(next(v for v in values if v != clicks[-1]))
        received.clear()
        for k, value in enumerate(clicks):
            if k:
                page.wait_for_timeout(int(rng.integers(60, 151)))  # the gap between clicks, the input under test
            # aimed at the slider where it is now, as a user does: the panel's text below changes
            # height as designs finish, and a scrolled panel then moves the slider
            page.mouse.click(*slider_aim(page, "g_m")(value))  # the aim settled, the gap kept short
        last = clicks[-1]

        def designed(last=last):
            o = session.state.outcome
            return (not session.worker.busy and o is not None and o.request.settings.gm == pytest.approx(last)
                    and session.state.settings[joint].gm == pytest.approx(last))

        try:
            wait_until(designed, 60, f"the design of the burst's last value g_m = {last} (clicks {clicks})")
        except AssertionError as exc:
            o = session.state.outcome
            raise AssertionError(f"{exc}: burst {burst} server g_m {session.gm.value}, page {page_value(page, 'g_m')}, designed "
                                 f"{o and o.request.settings.gm}, worker busy {session.worker.busy}, server received {received}") from None
        expect(slider(page, "g_m")[0]).to_have_attribute("aria-valuenow", js_number(last), timeout=10_000)
        assert session.gm.value == pytest.approx(last), clicks
    with page.expect_download(timeout=60_000) as info:
        page.get_by_role("button", name="Download gains").click()
    path = tmp_path / "gains.json"
    info.value.save_as(path)
    assert json.loads(path.read_text())["spec"]["gm"] == pytest.approx(last)
    assert page_value(page, "g_m") == pytest.approx(last) and session.state.outcome.request.settings.gm == pytest.approx(last)
    page.get_by_role("button", name="Reset spec").click()
    wait_until(lambda: session.state.settings[joint].gm == pytest.approx(2.0) and not session.worker.busy, 60, "the reset")


def test_whole_arm_verdict_follows_the_design_and_the_matrix_upload(page):
    # After a design the tab's coupled worker checks the tab's designs closed together with the
    # other joints' coupled-aware defaults on the matrix data; the page must show that verdict.
    from fjrtune.app.coupled import bundled_matrix
    from fjrtune.app.plots import EFFECTIVE_LOOP
    from fjrtune.solver.frf_matrix import FRFMatrixData

    session = page.session
    joint = session.state.joint
    click_slider(page, "g_m", 2.3)
    wait_until(lambda: session.state.settings[joint].gm == pytest.approx(2.3), 10, "the slider value on the server")
    wait_until(lambda: not session.worker.busy and session.state.outcome.request.settings.gm == pytest.approx(2.3), 180, "the design")
    design = session.state.outcome.design

    def verdict_of(design, source):
        v = session.coupled
        ok = v is not None and not session.coupled_worker.busy and v.request.designs.get(joint) is design
        return v if ok and v.matrix.source == source else None

    v = wait_until(lambda: verdict_of(design, "matrix.csv"), 120, "the whole-arm verdict of this design")
    shown = page.locator("#fjrtune-coupled")
    page.get_by_role("tab", name="Coupled").click()
    expect(shown).to_contain_text("Whole arm: stable" if v.stable else "Whole arm: UNSTABLE", timeout=30_000)
    if v.check.least_damped is None:  # the multi-start's design varies with the machine's load
        mode_text = "least damped mode: none resolved by the data"
    else:
        name, mode = v.check.least_damped
        mode_text = f"{name} {mode.freq_hz:.2f} Hz, decay {mode.decay_1_s:.2f} 1/s, |z| = {mode.pole_radius(0.001):.5f}"
    expect(shown).to_contain_text(mode_text)
    status = page.locator("xpath=//p[contains(., 'Whole arm:') and not(ancestor::*[@id='fjrtune-coupled'])]")
    # the status area says the verdict in a short line and the mode in its Details (issue 20 item 7)
    expect(status).to_contain_text("Whole arm: stable" if v.stable else "Whole arm: UNSTABLE")
    assert "least damped" not in status.inner_text()
    expect(page.locator("details", has_text="least damped mode").first).to_contain_text(mode_text)
    loops = v.loops(joint)
    traces = shown_traces(page, "Coupled", _label(EFFECTIVE_LOOP, loops[0]))
    np.testing.assert_allclose(traces[1]["x"], loops[0].L.real, rtol=1e-9, atol=1e-12)  # after the margin circle
    np.testing.assert_allclose(traces[1]["y"], loops[0].L.imag, rtol=1e-9, atol=1e-12)

    # with the other joints closed the design's own loop is an effective loop, and labelled so
    expect(shown).to_contain_text("the design's own loop is already an effective one")

    # an FRF matrix upload (its configurations named with markup) becomes the tab's matrix data:
    # the joint is redesigned on its effective plant there, and that design is checked on it
    cfgs = bundled_matrix().configs[:2]
    names = ["<b>pose A</b>", "<i>pose B</i>"]
    text = FRFMatrixData.from_arrays([c.freq_hz for c in cfgs], [c.response for c in cfgs], names=names).to_text()
    page.locator("input[type=file]").set_input_files(files=[{"name": "arm_matrix.csv", "mimeType": "text/csv", "buffer": text.encode()}])
    notification(page, "FRF matrix data loaded")
    wait_until(lambda: not session.worker.busy and session.state.outcome.data.names == names, 180, "the design on the uploaded matrix")
    v = wait_until(lambda: verdict_of(session.state.outcome.design, "arm_matrix.csv"), 60, "the verdict on the uploaded matrix")
    expect(shown).to_contain_text("on arm_matrix.csv (2 configurations)", timeout=30_000)
    for n in names:
        expect(shown).to_contain_text(n)  # as text, not markup
    assert page.locator("#fjrtune-coupled b:text('pose A'), #fjrtune-coupled i").count() == 0

    # a broken matrix file is refused with its line; the uploaded matrix stays the tab's
    lines = text.splitlines()
    k = next(i for i, line in enumerate(lines) if not line.startswith("#")) + 5
    cells = lines[k].split(",")
    cells[4] = "oops"
    lines[k] = ",".join(cells)
    page.locator("input[type=file]").set_input_files(files=[{"name": "broken_matrix.csv", "mimeType": "text/csv",
                                                             "buffer": ("\n".join(lines) + "\n").encode()}])
    notification(page, "Upload refused: broken_matrix.csv")
    expect(page.get_by_text(f"line {k + 1}").first).to_contain_text("broken_matrix.csv")
    assert session.matrix.source == "arm_matrix.csv"
    page.get_by_role("button", name="Reset spec").click()
    wait_until(lambda: session.state.settings[joint].gm == pytest.approx(2.0) and not session.worker.busy, 60, "the reset")


def test_upload_good_then_bad_csv(page, tmp_path):
    session = page.session
    joint = session.state.joint
    good = tmp_path / "measured_upload.csv"
    small_upload(joint).to_csv(good)
    page.locator("input[type=file]").set_input_files(str(good))
    notification(page, "FRF data loaded")
    wait_until(lambda: session.state.frf.source == "measured_upload.csv", 10, "the upload to become active")
    wait_until(lambda: session.state.outcome is not None and session.state.outcome.request.frf.source == "measured_upload.csv", 180, "the design on the uploaded data")
    expect(page.get_by_text("configurations:").first).to_contain_text("measured_upload.csv")

    lines = good.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line and not line.startswith("#")) + 2
    cells = lines[k].split(",")
    cells[1] = "not-a-number"
    lines[k] = ",".join(cells)
    bad = tmp_path / "broken_upload.csv"
    bad.write_text("\n".join(lines) + "\n")
    page.locator("input[type=file]").set_input_files(str(bad))
    notification(page, "Upload refused: broken_upload.csv")
    body = page.get_by_text(f"line {k + 1}").first.inner_text()
    assert "broken_upload.csv" in body
    assert session.state.frf.source == "measured_upload.csv"  # the previous data stays active


def test_download_gains_names_the_uploaded_file(page, tmp_path):
    session = page.session
    if session.state.frf.source != "measured_upload.csv":
        # run alone (or before the upload test): upload the file whose name the gains must carry
        good = tmp_path / "measured_upload.csv"
        small_upload(session.state.joint).to_csv(good)
        page.locator("input[type=file]").set_input_files(str(good))
        wait_until(lambda: session.state.frf.source == "measured_upload.csv", 10, "the upload to become active")
    wait_until(lambda: not session.worker.busy and session.state.outcome is not None
               and session.state.outcome.request.frf.source == "measured_upload.csv", 180, "a finished design on the upload")
    with page.expect_download(timeout=60_000) as info:
        page.get_by_role("button", name="Download gains").click()
    path = tmp_path / "gains.json"
    info.value.save_as(path)
    doc = json.loads(path.read_text())
    assert doc["format"] == "fjrtune.gains/1"
    assert doc["frf"]["source"] == session.state.frf.source
    expected = session.state.outcome.design.discrete
    np.testing.assert_allclose(doc["discrete"]["num"], expected.num, rtol=1e-12)
    np.testing.assert_allclose(doc["discrete"]["den"], expected.den, rtol=1e-12)


def test_two_tabs_tune_independently(app, browser, page):
    other = open_tab(app, browser, viewport={"width": 1200, "height": 800})
    try:
        second = other.session
        wait_until(lambda: not second.worker.busy, 180, "the second tab's first design")
        first = page.session
        gm_first = first.state.settings[first.state.joint].gm
        click_slider(other, "g_m", 1.9)
        wait_until(lambda: second.state.settings[second.state.joint].gm == pytest.approx(1.9), 10, "the second tab's slider")
        assert first.state.settings[first.state.joint].gm == gm_first
        assert second.state.frf is not first.state.frf or second.state.frf.source != "measured_upload.csv"
    finally:
        other.context.close()


# --- with the 3D arm ----------------------------------------------------------------------------


# the box of the page's largest canvas (the 3D view; others are small or not laid out yet), or null
VIEW_BOX = """() => { let best = null;
    for (const c of document.querySelectorAll('canvas')) {
        const b = c.getBoundingClientRect();
        if (b.width * b.height > (best ? best.width * best.height : 0)) best = {x: b.x, y: b.y, width: b.width, height: b.height};
    }
    return best; }"""


def view_box(pg) -> dict | None:
    return pg.evaluate(VIEW_BOX)


SCREENSHOT_VIEWPORTS = ({"width": 1600, "height": 1000}, {"width": 1280, "height": 800})


def test_screenshots_of_every_tab(robot_page, browser, tmp_path):
    # docs/screenshots/ holds these pictures (docs/dashboard.md shows them); refresh them with
    # FJRTUNE_SCREENSHOT_DIR=docs/screenshots python -m pytest tests/test_e2e_dashboard.py -k screenshots
    # (a plain run writes to a temporary folder). Each tab of a fresh browser tab with the 3D arm,
    # at each window size in turn (the same tab, resized: the page lays itself out again).
    from PIL import Image

    target = Path(os.environ.get("FJRTUNE_SCREENSHOT_DIR", tmp_path))
    target.mkdir(parents=True, exist_ok=True)
    pg = open_tab(robot_page.app, browser, viewport=SCREENSHOT_VIEWPORTS[0])
    try:
        session = pg.session
        wait_until(lambda: session.scene is not None and session.coupled is not None and not session.coupled_worker.busy,
                   180, "the whole-arm verdict")
        dismiss_webgl_notice(pg)
        for viewport in SCREENSHOT_VIEWPORTS:
            pg.set_viewport_size(viewport)
            wait_until(lambda: (box := view_box(pg)) is not None and colourful(pg.screenshot(clip=box)) > 0.002, 120,
                       "the arm and drums in the 3D view")
            tabs = pg.get_by_role("tab").all_inner_texts()
            assert {"Bode L", "Bode C", "S T U", "Steps", "Nyquist", "Coupled", "Margins", "Drumming"} <= {t.strip() for t in tabs}, tabs
            for name in tabs:
                name = name.strip()
                pg.get_by_role("tab", name=name, exact=True).click()
                # a tab's figure is drawn once it has data (the Drumming tab has none before a run)
                pg.wait_for_function(
                    """() => Array.from(document.querySelectorAll('.js-plotly-plot')).filter(gd => gd.offsetParent !== null)
                        .every(gd => (gd._fullData || []).length > 0 || gd.closest('[style*="display: none"]'))""", timeout=30_000)
                slug = re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")
                path = target / f"{viewport['width']}x{viewport['height']}-{slug}.png"
                pg.screenshot(path=str(path))
                with Image.open(path) as image:
                    assert image.size == (viewport["width"], viewport["height"])
        assert not page_errors(pg), page_errors(pg)
    finally:
        pg.context.close()


def test_screenshot_for_the_readme(robot_page, tmp_path):
    # The README's docs/screenshot.png is this picture; refresh it with
    # FJRTUNE_SCREENSHOT=docs/screenshot.png python -m pytest tests/test_e2e_dashboard.py -k screenshot
    # (a plain test run writes to a temporary folder and leaves the checkout untouched).
    from PIL import Image

    page, session = robot_page, robot_page.session
    page.get_by_role("tab", name="Bode L").click()
    wait_until(lambda: not session.worker.busy, 120, "the last design")
    dismiss_webgl_notice(page)
    plot_box = page.locator(".js-plotly-plot:visible").first.bounding_box()
    canvas_box = wait_until(lambda: view_box(page), 60, "the 3D view")
    # the 3D view is drawn once the meshes have arrived: wait until the drums (red) show
    wait_until(lambda: colourful(page.screenshot(clip=canvas_box)) > 0.002, 120, "the arm and drums in the 3D view")
    target = Path(os.environ.get("FJRTUNE_SCREENSHOT", tmp_path / "screenshot.png"))
    target.parent.mkdir(parents=True, exist_ok=True)
    png = page.screenshot(path=str(target))
    with Image.open(target) as image:
        assert image.size == (VIEWPORT["width"], VIEWPORT["height"])
    assert colourful(png, plot_box) > 0.01  # the Bode plot's lines, not a blank panel
    assert colourful(png, canvas_box) > 0.002


# The preview designs all 7 bundled joints; cvxpy may warn "Solution may be inaccurate" on one of
# them (the solver then checks the result on the full grid itself). Not the dashboard's warning.
@pytest.mark.filterwarnings("ignore:Solution may be inaccurate:UserWarning")
def test_drumming_preview_runs_in_a_worker_and_replays(robot_page, tmp_path):
    page, session = robot_page, robot_page.session
    page.get_by_role("tab", name="Drumming").click()  # the Run button is at the top of the tab
    page.get_by_role("button", name="Run drumming preview").click()
    # the UI stays live while it runs: a slider move is still served
    click_slider(page, "M_t", 1.5)
    wait_until(lambda: session.state.settings[session.state.joint].mt == pytest.approx(1.5), 10, "the slider during the preview")
    wait_until(lambda: session.preview.result is not None, 200, "the drumming preview")
    runs = session.preview.result.runs
    assert [r.label for r in runs] == ["fjrtune", "heuristic"]
    # the tab's design on its effective plant with the others' defaults: a stable arm
    (verdict,) = [n for n in session.preview.result.notes if n.startswith("fjrtune: whole arm on")]
    assert " stable," in verdict, verdict
    page.get_by_role("tab", name="Drumming").click()
    expect(page.locator("#fjrtune-rms tbody tr")).to_have_count(7)
    rms = page.locator("#fjrtune-rms").inner_text()
    assert "fjrtune free" in rms and "heuristic impact" in rms
    # timeline: scrub (once the page has the run's length), then play and pause
    t_end = session.preview.time.max
    expect(slider(page, "t [s]")[0]).to_have_attribute("aria-valuemax", js_number(t_end))
    click_slider(page, "t [s]", t_end / 2)
    wait_until(lambda: session.preview.time.value >= t_end / 4, 10, "the scrubbed time")
    wait_until(lambda: np.allclose(session.scene.q, runs[0].pose_at(session.preview.time.value)), 10, "the arm at the scrubbed time")
    page.get_by_role("button", name="Play", exact=True).click()
    t0 = session.preview.time.value
    wait_until(lambda: session.preview.time.value > t0 + 0.2, 10, "playback to advance")
    page.get_by_role("button", name="Pause", exact=True).click()
    wait_until(lambda: session.preview.paused.is_set(), 10, "the player to stop")
    paused = session.preview.time.value
    expect(slider(page, "t [s]")[0]).to_have_attribute("aria-valuenow", js_number(paused))
    assert session.preview.time.value == paused
    with page.expect_download(timeout=60_000) as info:
        page.get_by_role("button", name="Download HTML replay").click()
    path = tmp_path / "replay.html"
    info.value.save_as(path)
    text = path.read_text()
    assert text.startswith("<!DOCTYPE html>") and "fjrtune drumming replay" in text and "heuristic" in text


def test_an_alpha_no_slider_can_send_is_refused_and_the_design_stays(page):
    # log10 alpha = 400 (only another page could send it) overflowed in 10 ** 400; now it is an
    # impossible spec: said on the page, the settings and the design kept
    from fjrtune.app.settings import alpha_to_control

    session = page.session
    joint = session.state.joint
    wait_until(lambda: not session.worker.busy, 180, "the tab to be idle")
    before, outcome = session.state.settings[joint], session.state.outcome
    session.alpha.value = 400.0
    session.request_design()
    assert "outside the control's range" in html.unescape(session.status_md.content)  # escaped markup
    page.get_by_text("outside the control's range").first.wait_for(timeout=20_000)
    assert session.state.settings[joint] == before and session.state.outcome is outcome
    session.alpha.value = alpha_to_control(before.alpha)
    session.load_settings(before)
    wait_until(lambda: not session.worker.busy and session.state.outcome.request.settings == before, 60, "the design again")
